// The egonorm WebSocket protocol (docs/protocol.md): decode `hello` and `pose` messages
// into plain objects with typed arrays, and build the `subscribe` message.
//
// Arrays arrive as little-endian float32 / int32 bytes. They are copied into their own
// ArrayBuffers because a msgpack bin inside a message is not necessarily 4-byte aligned.

import { decode, encode } from './msgpack.js';

export const PROTOCOL_VERSION = 1;

const f32 = (b) => (b ? new Float32Array(b.slice().buffer) : new Float32Array(0));
const i32 = (b) => (b ? new Int32Array(b.slice().buffer) : new Int32Array(0));

function stream(m, isPerformer) {
  const sk = m.skeleton;
  const body = m.body ?? {};
  return {
    name: m.name,
    character: m.character ?? m.name,
    method: m.method ?? null,
    performer: m.performer ?? '',
    isPerformer,
    unitScale: m.unit_scale ?? 1,
    skeleton: {
      names: sk.names,
      parents: Int32Array.from(sk.parents),
      offsets: f32(sk.offsets),
      isEnd: sk.is_end ?? sk.names.map(() => false),
    },
    rest: { rot: f32(m.rest?.rot), pos: f32(m.rest?.pos) },
    humanoid: m.humanoid ?? {},
    body: {
      vertices: f32(body.vertices),
      vertJoint: i32(body.vert_joint),
      vertLocal: f32(body.vert_local),
      tris: i32(body.tris),
      triRegion: i32(body.tri_region),
      capJ0: i32(body.cap_j0),
      capJ1: i32(body.cap_j1),
      capRadius: f32(body.cap_radius),
      capRegion: i32(body.cap_region),
      regions: body.regions ?? [],
      handRadius: body.hand_radius ?? 0.04,
      handDir: f32(body.hand_dir ?? []),
      handLength: body.hand_length ?? [0, 0],
      footRadius: body.foot_radius ?? 0.06,
      floor: body.floor ?? 0,
      height: body.height ?? 1.7,
    },
  };
}

// Returns {type: 'hello', protocol, serverTime, streams: [...]},
// {type: 'pose', avatar, seq, tCapture, tIngest, tRetarget, tSend, rot, trans, pos, contacts},
// {type: 'poses', poses: [pose, ...]} (a bundle: several streams' poses in one message),
// or {type: <other>} for messages this viewer does not use.
export function decodeMessage(data) {
  const m = decode(data);
  if (m?.type === 'poses') {
    if (!Array.isArray(m.poses)) throw new Error('poses: expected a list of pose messages');
    return { type: 'poses', poses: m.poses.map((b) => decodeMessage(b)).filter((p) => p.type === 'pose') };
  }
  if (m === null || typeof m !== 'object' || typeof m.type !== 'string') {
    throw new Error('not an egonorm message (expected a map with a "type")');
  }
  if (m.type === 'pose') {
    return {
      type: 'pose', avatar: m.avatar, seq: m.seq,
      tCapture: m.t_capture ?? null, tIngest: m.t_ingest ?? null,
      tRetarget: m.t_retarget ?? null, tSend: m.t_send ?? null,
      rot: f32(m.rot), trans: f32(m.trans), pos: f32(m.pos), contacts: m.contacts ?? null,
    };
  }
  if (m.type === 'hello') {
    if (m.protocol !== PROTOCOL_VERSION) {
      throw new Error(`server speaks protocol ${m.protocol}, this viewer ${PROTOCOL_VERSION}`);
    }
    const streams = [
      ...(m.performers ?? []).map((p) => stream(p, true)),
      ...(m.avatars ?? []).map((a) => stream(a, false)),
    ];
    return { type: 'hello', protocol: m.protocol, server: m.server ?? '',
      serverTime: m.server_time ?? null, streams };
  }
  return { type: m.type };
}

// `bundle: true` lets the server send the poses of several streams in one message.
export function subscribeMessage(names) {
  return encode({ type: 'subscribe', avatars: names, bundle: true });
}
