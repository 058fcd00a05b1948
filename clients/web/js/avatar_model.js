// An avatar's own model (VRM / glTF, served by the egonorm server at /avatars/...), loaded
// with three.js's GLTFLoader and @pixiv/three-vrm, skinned by three and posed from the
// stream: each skeleton joint of the stream is a glTF node (`nodes` of /avatars/index.json).
//
// egonorm's frame is the file's, except for VRM 0.x models (they face -Z): egonorm turns them
// half round about Y, so the model sits in a wrapper turned by pi and its poses are turned
// back: a local rotation (w, x, y, z) becomes (w, -x, y, -z), a position (x, y, z) (-x, y, -z).

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { VRMLoaderPlugin } from '@pixiv/three-vrm';

// {stream: {url, kind, nodes}} of the server's avatars read from model files ({} if none).
export async function fetchAvatarIndex(location) {
  const token = new URLSearchParams(location.search).get('token');
  const res = await fetch(`/avatars/index.json${token ? `?token=${encodeURIComponent(token)}` : ''}`);
  if (!res.ok) return {};
  return res.json();
}

export async function loadAvatarModel(entry, location) {
  const token = new URLSearchParams(location.search).get('token');
  const loader = new GLTFLoader();
  loader.register((parser) => new VRMLoaderPlugin(parser));
  const url = `${entry.url}${token ? `?token=${encodeURIComponent(token)}` : ''}`;
  const gltf = await loader.loadAsync(url);
  return new AvatarModel(gltf, entry);
}

const _m = new THREE.Matrix4();
const _inv = new THREE.Matrix4();
const _pp = new THREE.Vector3();
const _pq = new THREE.Quaternion();
const _ps = new THREE.Vector3();
const _q = new THREE.Quaternion();
const _p = new THREE.Vector3();

export class AvatarModel {
  constructor(gltf, entry) {
    this.turned = entry.kind === 'vrm0';
    this.scene = gltf.scene;
    this.root = new THREE.Group(); // egonorm's frame
    this.root.name = 'avatar-model';
    if (this.turned) this.root.rotation.y = Math.PI;
    this.root.add(this.scene);
    const byNode = new Map();
    this.scene.traverse((o) => {
      const a = gltf.parser.associations.get(o);
      if (a && a.nodes !== undefined && !byNode.has(a.nodes)) byNode.set(a.nodes, o);
      if (o.isMesh) { o.castShadow = true; o.frustumCulled = false; }
    });
    this.joints = entry.nodes.map((n) => byNode.get(n) ?? null);
    if (this.joints.some((o) => o === null)) {
      throw new Error(`avatar model ${entry.url}: some skeleton nodes are not in its scene`);
    }
    this.parentJoint = this.joints.map((o) => this.joints.indexOf(o.parent));
  }

  // Pose from the stream: local rotations `rot` (J*4, w x y z) and world positions `pos`
  // (J*3, metres), egonorm's frame. Joints whose parent is a joint get their local rotation;
  // the others (the root) their world pose relative to the model's scene.
  setPose(rot, pos) {
    const s = this.turned ? -1 : 1;
    this.scene.updateMatrixWorld(true);
    _inv.copy(this.scene.matrixWorld).invert();
    for (let j = 0; j < this.joints.length; j++) {
      const o = this.joints[j];
      const w = rot[4 * j], x = rot[4 * j + 1], y = rot[4 * j + 2], z = rot[4 * j + 3];
      if (this.parentJoint[j] >= 0) {
        o.quaternion.set(s * x, y, s * z, w);
        continue;
      }
      // world rotation of a root joint = its local rotation in the stream
      _q.set(s * x, rot[4 * j + 2], s * z, w);
      _p.set(s * pos[3 * j], pos[3 * j + 1], s * pos[3 * j + 2]);
      _m.multiplyMatrices(_inv, o.parent.matrixWorld).decompose(_pp, _pq, _ps);
      _pq.invert();
      o.quaternion.copy(_pq).multiply(_q);
      o.position.copy(_p).sub(_pp).applyQuaternion(_pq).divide(_ps);
      o.updateMatrixWorld(true);
    }
  }

  dispose() {
    this.root.removeFromParent();
    this.scene.traverse((o) => {
      if (o.geometry) o.geometry.dispose();
      const mats = Array.isArray(o.material) ? o.material : (o.material ? [o.material] : []);
      mats.forEach((m) => m.dispose());
    });
  }
}
