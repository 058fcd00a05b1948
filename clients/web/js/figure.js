// One stream drawn in the scene: its body model (head/torso mesh skinned rigidly per vertex,
// limb capsules, hand and foot spheres), its skeleton (lines and joint dots), a label and,
// for an avatar read from a VRM/glTF file, that model (attachModel; see avatar_model.js).
// `setPose` stores the latest pose; `update` applies it (once per rendered frame).

import * as THREE from 'three';
import { CSS2DObject } from 'three/addons/renderers/CSS2DRenderer.js';
import { ContactFinder, contactsFromServer } from './contacts.js';
import { point, skinVertices, worldRotations } from './kinematics.js';
import { CONTACT_COLOR } from './layout.js';

const UNIT_SPHERE = new THREE.SphereGeometry(1, 24, 16);
const UNIT_TUBE = new THREE.CylinderGeometry(1, 1, 1, 20, 1, true);
const JOINT_DOT = new THREE.SphereGeometry(0.011, 10, 8);
const Y = new THREE.Vector3(0, 1, 0);
const HOT = new THREE.Color(CONTACT_COLOR); // no figure colour is near it (layout.js)
const REGION_SHADE = { head: 1.12, chest: 1.0, belly: 0.9, pelvis: 0.8 };

const hotMaterial = new THREE.MeshStandardMaterial({
  color: 0xffc870, emissive: 0xff7a1a, emissiveIntensity: 0.9, roughness: 0.4,
});

export class Figure {
  constructor(info, color) {
    this.info = info;
    this.color = new THREE.Color(color);
    this.group = new THREE.Group();
    this.group.name = info.name;
    const J = info.skeleton.parents.length;
    this.G = new Float32Array(J * 4);
    this.P = Float32Array.from(info.rest.pos.length === J * 3 ? info.rest.pos : new Float32Array(J * 3));
    this.rot = info.rest.rot.length === J * 4 ? info.rest.rot : null;
    this.verts = new Float32Array(info.body.vertJoint.length * 3);
    this.pending = null;
    this.contacts = [];
    this.finder = new ContactFinder(info);
    this.skin = new THREE.MeshStandardMaterial({ color: this.color, roughness: 0.55, metalness: 0.05 });
    this.buildMesh();
    this.buildLimbs();
    this.buildSkeleton();
    this.buildLabel();
    this.pending = this.rot ? { rot: this.rot, pos: this.P, contacts: null } : null;
    this.update();
  }

  buildMesh() {
    const b = this.info.body;
    const n = b.tris.length; // 3 vertices per triangle: flat shading and a colour per region
    const geom = new THREE.BufferGeometry();
    geom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(n * 3), 3));
    geom.setAttribute('color', new THREE.BufferAttribute(new Float32Array(n * 3), 3));
    this.baseColors = new Float32Array(n * 3);
    for (let t = 0; t < b.triRegion.length; t++) {
      const shade = REGION_SHADE[b.regions[b.triRegion[t]]] ?? 1;
      const c = this.color.clone().multiplyScalar(shade);
      for (let k = 0; k < 3; k++) c.toArray(this.baseColors, 9 * t + 3 * k);
    }
    const mat = new THREE.MeshStandardMaterial({
      vertexColors: true, flatShading: true, roughness: 0.6, metalness: 0.05,
    });
    this.mesh = new THREE.Mesh(geom, mat);
    this.mesh.castShadow = true;
    this.mesh.frustumCulled = false;
    this.body = new THREE.Group();
    this.body.add(this.mesh);
    this.group.add(this.body);
  }

  buildLimbs() {
    const b = this.info.body;
    const h = this.info.humanoid;
    this.limbs = [];
    const addCapsule = (j0, j1, radius, region) => {
      const parts = [new THREE.Mesh(UNIT_TUBE, this.skin), new THREE.Mesh(UNIT_SPHERE, this.skin),
        new THREE.Mesh(UNIT_SPHERE, this.skin)];
      parts.forEach((m) => { m.castShadow = true; this.body.add(m); });
      this.limbs.push({ j0, j1, radius, region, parts });
    };
    for (let k = 0; k < b.capJ0.length; k++) {
      addCapsule(b.capJ0[k], b.capJ1[k], b.capRadius[k], b.regions[b.capRegion[k]]);
    }
    for (const side of ['left', 'right']) {
      const hand = h[`${side}Hand`];
      if (hand !== undefined) addCapsule(hand, hand, b.handRadius, `${side}Hand`);
      const foot = h[`${side}Foot`];
      const toes = h[`${side}Toes`] ?? foot;
      if (foot !== undefined) addCapsule(foot, toes, 0.55 * b.footRadius, `${side}Foot`);
    }
  }

  buildSkeleton() {
    const parents = this.info.skeleton.parents;
    const pairs = [];
    for (let j = 1; j < parents.length; j++) pairs.push(parents[j], j);
    this.bonePairs = pairs;
    const geom = new THREE.BufferGeometry();
    geom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(pairs.length * 3), 3));
    const lineMat = new THREE.LineBasicMaterial({
      color: 0xf4f7ff, transparent: true, opacity: 0.75, depthTest: false,
    });
    this.bones = new THREE.LineSegments(geom, lineMat);
    this.bones.renderOrder = 10;
    this.bones.frustumCulled = false;
    const dotMat = new THREE.MeshBasicMaterial({ color: 0xffffff, depthTest: false, transparent: true });
    this.dots = new THREE.InstancedMesh(JOINT_DOT, dotMat, parents.length);
    this.dots.renderOrder = 11;
    this.dots.frustumCulled = false;
    this.skeleton = new THREE.Group();
    this.skeleton.add(this.bones, this.dots);
    this.group.add(this.skeleton);
  }

  buildLabel() {
    const el = document.createElement('div');
    el.className = 'label';
    const name = document.createElement('div');
    name.className = 'label-name';
    name.textContent = this.info.isPerformer ? this.info.performer : this.info.name;
    name.style.setProperty('--swatch', `#${this.color.getHexString()}`);
    const sub = document.createElement('div');
    sub.className = 'label-sub';
    sub.textContent = this.info.isPerformer
      ? `performer · ${this.info.character}`
      : `${this.info.character} · ${this.info.method}`;
    this.contactEl = document.createElement('div');
    this.contactEl.className = 'label-contacts';
    el.append(name, sub, this.contactEl);
    this.label = new CSS2DObject(el);
    this.group.add(this.label);
  }

  setPose(pose) {
    this.pending = pose;
  }

  // Show the avatar's own model (an AvatarModel), posed with the figure from now on.
  attachModel(model) {
    this.model = model;
    this.group.add(model.root);
    if (this.lastRot) model.setPose(this.lastRot, this.P);
  }

  // Apply the latest pose; returns true when something changed.
  update() {
    const pose = this.pending;
    if (!pose) return false;
    this.pending = null;
    const parents = this.info.skeleton.parents;
    if (pose.rot.length !== parents.length * 4 || pose.pos.length !== parents.length * 3) {
      throw new Error(`${this.info.name}: pose has ${pose.rot.length / 4} joints, skeleton ${parents.length}`);
    }
    worldRotations(parents, pose.rot, this.G);
    this.P.set(pose.pos);
    this.lastRot = pose.rot;
    if (this.model) this.model.setPose(pose.rot, this.P);
    skinVertices(this.info.body.vertJoint, this.info.body.vertLocal, this.G, this.P, this.verts);
    this.contacts = contactsFromServer(pose.contacts, this.info.body.regions)
      ?? this.finder.find(this.P, this.verts, this.G);
    this.updateMesh();
    this.updateLimbs();
    this.updateSkeleton();
    this.updateLabel();
    return true;
  }

  updateMesh() {
    const b = this.info.body;
    const pos = this.mesh.geometry.attributes.position;
    const col = this.mesh.geometry.attributes.color;
    const hot = new Set(this.contacts.map((c) => c.region));
    for (let i = 0; i < b.tris.length; i++) {
      const v = b.tris[i];
      pos.array[3 * i] = this.verts[3 * v];
      pos.array[3 * i + 1] = this.verts[3 * v + 1];
      pos.array[3 * i + 2] = this.verts[3 * v + 2];
    }
    col.array.set(this.baseColors);
    for (let t = 0; t < b.triRegion.length; t++) {
      if (hot.has(b.regions[b.triRegion[t]])) {
        for (let k = 0; k < 3; k++) HOT.toArray(col.array, 9 * t + 3 * k);
      }
    }
    pos.needsUpdate = true;
    col.needsUpdate = true;
    this.mesh.geometry.computeVertexNormals();
  }

  updateLimbs() {
    const hot = new Set(this.contacts.flatMap((c) => [c.region, `${c.side}Hand`]));
    const a = new THREE.Vector3();
    const b = new THREE.Vector3();
    for (const limb of this.limbs) {
      a.fromArray(point(this.P, limb.j0));
      b.fromArray(point(this.P, limb.j1));
      const [tube, capA, capB] = limb.parts;
      const len = a.distanceTo(b);
      tube.visible = len > 1e-4;
      if (tube.visible) {
        tube.position.copy(a).add(b).multiplyScalar(0.5);
        tube.quaternion.setFromUnitVectors(Y, b.clone().sub(a).divideScalar(len));
        tube.scale.set(limb.radius, len, limb.radius);
      }
      capA.position.copy(a);
      capB.position.copy(b);
      capA.scale.setScalar(limb.radius);
      capB.scale.setScalar(limb.radius);
      const mat = hot.has(limb.region) ? hotMaterial : this.skin;
      limb.parts.forEach((m) => { m.material = mat; });
    }
  }

  updateSkeleton() {
    const arr = this.bones.geometry.attributes.position.array;
    this.bonePairs.forEach((j, i) => {
      arr[3 * i] = this.P[3 * j];
      arr[3 * i + 1] = this.P[3 * j + 1];
      arr[3 * i + 2] = this.P[3 * j + 2];
    });
    this.bones.geometry.attributes.position.needsUpdate = true;
    const m = new THREE.Matrix4();
    for (let j = 0; j < this.P.length / 3; j++) {
      m.makeTranslation(this.P[3 * j], this.P[3 * j + 1], this.P[3 * j + 2]);
      this.dots.setMatrixAt(j, m);
    }
    this.dots.instanceMatrix.needsUpdate = true;
  }

  updateLabel() {
    const head = this.info.humanoid.head ?? 0;
    const top = this.P[3 * head + 1] + 0.16 * this.info.body.height;
    this.label.position.set(this.P[3 * head], top, this.P[3 * head + 2]);
    const words = (name) => name.replace(/([A-Z])/g, ' $1').toLowerCase();
    const text = this.contacts.map((c) => `${c.side} hand → ${words(c.region)}`);
    const joined = [...new Set(text)].join('\n');
    if (this.contactEl.textContent !== joined) this.contactEl.textContent = joined;
  }

  // World position of the hips (for the camera to follow), in scene coordinates.
  anchor(out) {
    const hips = this.info.humanoid.hips ?? 0;
    return out.fromArray(point(this.P, hips)).add(this.group.position);
  }

  // Heading of the body around Y [rad]: 0 when it faces +Z (left shoulder towards +X).
  facing() {
    const h = this.info.humanoid;
    const l = h.leftUpperArm ?? h.leftUpperLeg;
    const r = h.rightUpperArm ?? h.rightUpperLeg;
    if (l === undefined || r === undefined) return null;
    const lx = this.P[3 * l] - this.P[3 * r];
    const lz = this.P[3 * l + 2] - this.P[3 * r + 2];
    return Math.hypot(lx, lz) > 1e-6 ? Math.atan2(-lz, lx) : null;
  }

  dispose() {
    if (this.model) this.model.dispose();
    this.group.removeFromParent();
    this.label.element.remove();
    this.mesh.geometry.dispose();
    this.bones.geometry.dispose();
    [this.skin, this.mesh.material, this.bones.material, this.dots.material].forEach((m) => m.dispose());
    this.dots.dispose();
  }
}
