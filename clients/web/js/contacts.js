// Hand contacts, computed on the client with the evaluation's definition
// (egonorm_core/metrics.py). A hand is a capsule of the hand radius from the wrist along the
// hand bone (body.handDir in the wrist's frame, body.handLength), sampled at 0, 1/4, 1/2,
// 3/4 and 1 of its length. The surface distance of a hand to a region is the smallest over
// the samples of: for a head or torso region, the sample's distance to the region's closest
// triangle minus the hand radius (negated when the sample is inside the closed mesh, for
// the region of the closest triangle); for a limb capsule the distance to its axis minus its
// radius and the hand radius; for the other hand the smallest sample-to-sample distance
// minus two hand radii. A hand's own arm never counts. Contact: surface distance <= delta
// = 1.5 cm x height / 1.7 m.

import { point, pointSegmentDistance, pointTriangleDistance, windingNumber } from './kinematics.js';

const CONTACT_M = 0.015;
const REFERENCE_HEIGHT_M = 1.7;
const SIDES = ['left', 'right'];
const HAND_SAMPLES = [0, 0.25, 0.5, 0.75, 1];

// Points along hand e's capsule axis (the wrist alone without world rotations G or a length).
function handPoints(body, hand, e, P, G) {
  const p = point(P, hand);
  const len = body.handLength?.[e] ?? 0;
  if (!G || !(len > 0) || !body.handDir || body.handDir.length < 6) return [p];
  const w = G[4 * hand], x = G[4 * hand + 1], y = G[4 * hand + 2], z = G[4 * hand + 3];
  const vx = body.handDir[3 * e], vy = body.handDir[3 * e + 1], vz = body.handDir[3 * e + 2];
  const tx = 2 * (y * vz - z * vy), ty = 2 * (z * vx - x * vz), tz = 2 * (x * vy - y * vx);
  const d = [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz),
    vz + w * tz + (x * ty - y * tx)];
  return HAND_SAMPLES.map((f) => [p[0] + f * len * d[0], p[1] + f * len * d[1],
    p[2] + f * len * d[2]]);
}

export class ContactFinder {
  constructor(info) {
    const b = info.body;
    this.body = b;
    this.delta = (CONTACT_M * b.height) / REFERENCE_HEIGHT_M;
    this.hands = SIDES.map((s) => info.humanoid[`${s}Hand`] ?? -1);
    this.own = SIDES.map((s) => new Set([`${s}UpperArm`, `${s}LowerArm`]));
    this.capsules = Array.from(b.capJ0, (j0, k) => ({
      j0, j1: b.capJ1[k], radius: b.capRadius[k], region: b.regions[b.capRegion[k]],
    }));
  }

  // Surface distances of hand e (0 left, 1 right) to every region it can touch:
  // Map region name -> metres. P: joint world positions (J*3); verts: posed mesh (V*3);
  // G: joint world rotations (J*4), for the hand's capsule (without it: the wrist only).
  distances(e, P, verts, G = null) {
    const b = this.body;
    const rh = b.handRadius;
    const out = new Map();
    const keep = (region, d) => {
      const prev = out.get(region);
      if (prev === undefined || d < prev) out.set(region, d);
    };
    const others = this.hands[1 - e] >= 0 ? handPoints(b, this.hands[1 - e], 1 - e, P, G) : [];
    for (const p of handPoints(b, this.hands[e], e, P, G)) {
      const cur = new Map();
      let closest = Infinity;
      let closestRegion = null;
      for (let t = 0; t < b.triRegion.length; t++) {
        const tri = [0, 1, 2].map((k) => point(verts, b.tris[3 * t + k]));
        const d = pointTriangleDistance(p, ...tri);
        const region = b.regions[b.triRegion[t]];
        const prev = cur.get(region);
        if (prev === undefined || d - rh < prev) cur.set(region, d - rh);
        if (d < closest) { closest = d; closestRegion = region; }
      }
      if (closestRegion !== null && Math.abs(windingNumber(p, verts, b.tris)) > 0.5) {
        cur.set(closestRegion, -closest - rh);
      }
      for (const [region, d] of cur) keep(region, d);
      for (const cap of this.capsules) {
        if (this.own[e].has(cap.region)) continue;
        keep(cap.region, pointSegmentDistance(p, point(P, cap.j0), point(P, cap.j1))
          - cap.radius - rh);
      }
      for (const q of others) {
        keep(`${SIDES[1 - e]}Hand`, Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]) - 2 * rh);
      }
    }
    return out;
  }

  // Contacts of this frame: [{side: 'left'|'right', region, distance}], closest first.
  find(P, verts, G = null) {
    const out = [];
    this.hands.forEach((hand, e) => {
      if (hand < 0) return;
      for (const [region, d] of this.distances(e, P, verts, G)) {
        if (d <= this.delta) out.push({ side: SIDES[e], region, distance: d });
      }
    });
    return out.sort((x, y) => x.distance - y.distance);
  }
}

// Server-sent contacts, when a pose carries them, in the same shape (best effort: a list of
// {hand|effector|side, region} maps or [side, region] pairs).
export function contactsFromServer(list, regions) {
  if (!Array.isArray(list)) return null;
  return list.map((c) => {
    const side = Array.isArray(c) ? c[0] : (c.side ?? c.hand ?? c.effector);
    const region = Array.isArray(c) ? c[1] : c.region;
    return {
      side: String(side).replace(/Hand$/, ''),
      region: typeof region === 'number' ? regions[region] : region,
      distance: c.distance ?? 0,
    };
  });
}
