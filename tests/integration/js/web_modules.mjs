// Run the viewer's own modules (clients/web/js) in node on real server messages.
//
//   node web_modules.mjs INPUT.json
//
// INPUT: {"hello": base64, "poses": [base64, ...], "bundle": base64, "subscribe": [names]}:
// messages as the server sends them. Prints JSON: the decoded streams, per pose the posed
// mesh vertices, both hands' surface distances to every region and the contacts, as the
// viewer computes them; the (avatar, seq) of the poses in the bundle; and the viewer's
// subscribe message (base64).

import { readFileSync } from 'node:fs';

const web = new URL('../../../clients/web/js/', import.meta.url);
const { decodeMessage, subscribeMessage } = await import(new URL('protocol.js', web));
const { worldRotations, skinVertices } = await import(new URL('kinematics.js', web));
const { ContactFinder } = await import(new URL('contacts.js', web));

const input = JSON.parse(readFileSync(process.argv[2], 'utf8'));
const bytes = (b64) => new Uint8Array(Buffer.from(b64, 'base64'));

const hello = decodeMessage(bytes(input.hello));
const streams = new Map(hello.streams.map((s) => [s.name, s]));
const finders = new Map(hello.streams.map((s) => [s.name, new ContactFinder(s)]));

const poses = input.poses.map((b64) => {
  const pose = decodeMessage(bytes(b64));
  const info = streams.get(pose.avatar);
  const J = info.skeleton.parents.length;
  const G = worldRotations(info.skeleton.parents, pose.rot, new Float32Array(J * 4));
  const verts = skinVertices(info.body.vertJoint, info.body.vertLocal, G, pose.pos,
    new Float32Array(info.body.vertJoint.length * 3));
  const finder = finders.get(pose.avatar);
  const distances = [0, 1].map((e) => Object.fromEntries(finder.distances(e, pose.pos, verts, G)));
  return { avatar: pose.avatar, seq: pose.seq, tSend: pose.tSend, verts: Array.from(verts),
    distances, contacts: finder.find(pose.pos, verts, G) };
});

process.stdout.write(JSON.stringify({
  protocol: hello.protocol,
  streams: hello.streams.map((s) => ({ name: s.name, isPerformer: s.isPerformer,
    joints: s.skeleton.names.length, vertices: s.body.vertJoint.length,
    delta: finders.get(s.name).delta })),
  poses,
  bundle: input.bundle ? decodeMessage(bytes(input.bundle)).poses.map((p) => [p.avatar, p.seq]) : null,
  subscribe: Buffer.from(subscribeMessage(input.subscribe ?? [])).toString('base64'),
}));
