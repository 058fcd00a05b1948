// Load a glTF / GLB / VRM file with three.js's GLTFLoader (and @pixiv/three-vrm's
// VRMLoaderPlugin) and print what a three.js app sees, as JSON.
//
//   node load_gltf.mjs FILE [--web DIR]
//
// DIR is clients/web (its node_modules hold three and @pixiv/three-vrm).
// Output: {nodes: {name: [x, y, z]}} world positions of every named node in the rest pose
// (glTF axes, metres), and for a VRM {vrm: {meta, humanoid: {bone: node name}}} as
// three-vrm reads the humanoid.

import { readFileSync } from 'node:fs';
import { pathToFileURL } from 'node:url';

const argv = process.argv.slice(2);
let file = null;
let web = null;
for (let i = 0; i < argv.length; i++) {
  if (argv[i] === '--web') web = argv[++i];
  else file = argv[i];
}
if (!file) throw new Error('usage: node load_gltf.mjs FILE [--web DIR]');
const webDir = web
  ? pathToFileURL(web.endsWith('/') ? web : web + '/')
  : new URL('../../../clients/web/', import.meta.url);
const mod = (p) => import(new URL(`node_modules/${p}`, webDir).href);
const THREE = await mod('three/build/three.module.js');
const { GLTFLoader } = await mod('three/examples/jsm/loaders/GLTFLoader.js');
const { VRMLoaderPlugin } = await mod('@pixiv/three-vrm/lib/three-vrm.module.js');

// three's FileLoader (used for a .gltf's data: URI buffers) reports progress with the
// browser's ProgressEvent, which Node lacks
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) { super(type); Object.assign(this, init); }
};

const bytes = readFileSync(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const loader = new GLTFLoader();
loader.register((parser) => new VRMLoaderPlugin(parser));
const gltf = await new Promise((resolve, reject) => loader.parse(data, '', resolve, reject));

const scene = gltf.scene;
scene.updateMatrixWorld(true);
const nodes = {};
const v = new THREE.Vector3();
scene.traverse((o) => {
  if (o.name && !(o.name in nodes)) nodes[o.name] = o.getWorldPosition(v).toArray();
});
const out = { nodes };
const vrm = gltf.userData.vrm;
if (vrm) {
  const humanoid = {};
  for (const [bone, entry] of Object.entries(vrm.humanoid.humanBones)) {
    if (entry?.node) humanoid[bone] = entry.node.name;
  }
  out.vrm = { metaVersion: vrm.meta?.metaVersion ?? null, humanoid };
}
process.stdout.write(JSON.stringify(out));
