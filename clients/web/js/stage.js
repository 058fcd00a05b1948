// The scene around the figures: renderer, lights, floor and grid, an orbit camera that can
// follow the performers, and the label layer. Figures are laid out one row per performer
// (the performer first, then its avatars), the rows side by side along X (layout.js
// `rowSlots`), every body standing on y = 0; labels that would overlap on screen move up
// (layout.js `stagger`).

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { CSS2DRenderer } from 'three/addons/renderers/CSS2DRenderer.js';
import { rowSlots, stagger } from './layout.js';

const BACKGROUND = 0x151821;
const Y = new THREE.Vector3(0, 1, 0);

export class Stage {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.renderer.shadowMap.enabled = true;
    this.renderer.shadowMap.type = THREE.PCFSoftShadowMap;
    this.renderer.toneMapping = THREE.ACESFilmicToneMapping;
    this.renderer.toneMappingExposure = 1.05;
    container.appendChild(this.renderer.domElement);

    this.labels = new CSS2DRenderer();
    this.labels.domElement.className = 'labels';
    container.appendChild(this.labels.domElement);

    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.scene.fog = new THREE.Fog(BACKGROUND, 9, 28);
    this.camera = new THREE.PerspectiveCamera(38, 1, 0.05, 100);
    this.camera.position.set(0, 1.7, 6);
    this.controls = new OrbitControls(this.camera, this.labels.domElement);
    this.controls.target.set(0, 0.95, 0);
    this.controls.enableDamping = true;
    this.controls.maxPolarAngle = Math.PI * 0.495;
    this.controls.minDistance = 1;
    this.controls.maxDistance = 30;
    this.follow = true; // the orbit target follows the figures
    this.turn = true; // the row and the camera turn with the performer's heading
    this.heading = 0;
    this.rows = [];
    this.userMoved = false;
    this.controls.addEventListener('start', () => { this.userMoved = true; });

    this.addLights();
    this.addFloor();
    this.resize();
    window.addEventListener('resize', () => {
      this.resize();
      if (!this.userMoved && this.framed) this.frame(...this.framed);
    });
  }

  addLights() {
    this.scene.add(new THREE.HemisphereLight(0xdfe9ff, 0x2a2630, 1.3));
    const key = new THREE.DirectionalLight(0xfff1de, 2.6);
    key.position.set(3, 6, 4);
    key.castShadow = true;
    key.shadow.mapSize.set(2048, 2048);
    const s = key.shadow.camera;
    s.left = -8; s.right = 8; s.top = 8; s.bottom = -8; s.near = 0.5; s.far = 25;
    key.shadow.bias = -0.0005;
    key.shadow.radius = 4;
    this.key = key;
    this.scene.add(key, key.target);
    const rim = new THREE.DirectionalLight(0x8fb4ff, 1.3);
    rim.position.set(-4, 3, -5);
    this.scene.add(rim);
  }

  addFloor() {
    // a lit disc that travels with the camera target (a soft stage light on the floor)
    // over a grid that stays put (it shows the performer moving)
    const c = document.createElement('canvas');
    c.width = c.height = 256;
    const g = c.getContext('2d');
    const grad = g.createRadialGradient(128, 128, 0, 128, 128, 128);
    grad.addColorStop(0, '#3a4258');
    grad.addColorStop(0.45, '#262b3a');
    grad.addColorStop(1, '#151821');
    g.fillStyle = grad;
    g.fillRect(0, 0, 256, 256);
    const tex = new THREE.CanvasTexture(c);
    tex.colorSpace = THREE.SRGBColorSpace;
    this.floor = new THREE.Mesh(
      new THREE.CircleGeometry(16, 64).rotateX(-Math.PI / 2),
      new THREE.MeshStandardMaterial({ map: tex, roughness: 0.92, metalness: 0 }),
    );
    this.floor.receiveShadow = true;
    this.scene.add(this.floor);
    const grid = new THREE.GridHelper(60, 120, 0x737f9c, 0x3a4258);
    grid.material.transparent = true;
    grid.material.opacity = 0.45;
    grid.position.y = 0.002;
    this.scene.add(grid);
  }

  resize() {
    const w = this.container.clientWidth || window.innerWidth;
    const h = this.container.clientHeight || window.innerHeight;
    this.renderer.setSize(w, h);
    this.labels.setSize(w, h);
    this.camera.aspect = w / h;
    // Centre the scene in the part of the window the side panel leaves free.
    const panel = document.getElementById('panel');
    const covered = panel && w > 900 ? panel.offsetWidth + 24 : 0;
    this.freeAspect = (w - covered) / h;
    this.camera.setViewOffset(w, h, covered / 2, 0, w, h);
    this.camera.updateProjectionMatrix();
  }

  // Place figures (array of rows of Figure) side by side; frame them with the camera.
  layout(rows) {
    // each row is centred on where its performer stood in the rest (calibration) pose
    const rest = (fig) => {
      const h = fig.info.humanoid.hips ?? 0;
      const p = fig.info.rest.pos;
      return p.length > 3 * h + 2 ? [p[3 * h], p[3 * h + 2]] : [0, 0];
    };
    const { slots, width, tall } = rowSlots(rows.map((row) => {
      const [x, z] = rest(row.find((f) => f.info.isPerformer) ?? row[0]);
      return row.map((f) => ({ height: f.info.body.height, floor: f.info.body.floor,
        restX: x, restZ: z }));
    }));
    rows.forEach((row, r) => row.forEach((fig, i) => {
      const s = slots[r][i];
      fig.slot = new THREE.Vector3(s.x, s.y, s.z);
    }));
    this.rows = rows;
    this.heading = 0;
    this.snap = true; // the first heading is taken at once, later ones smoothly
    this.place();
    this.framed = [width, tall];
    if (!this.userMoved) this.frame(width, tall);
  }

  // Move labels that cover each other apart (one layout read per frame).
  unstackLabels() {
    const els = this.rows.flat().filter((f) => f.group.visible && f.label.visible)
      .map((f) => f.label.element).filter((el) => el.style.display !== 'none');
    const rects = els.map((el) => {
      const r = el.getBoundingClientRect();
      const off = el.egonormOffset ?? 0;
      return { left: r.left, top: r.top + off, width: r.width, height: r.height };
    });
    stagger(rects).forEach((off, i) => {
      if (els[i].egonormOffset !== off) {
        els[i].egonormOffset = off;
        els[i].style.marginTop = `${-off}px`;
      }
    });
  }

  // Put the camera where a row `width` metres wide of figures `tall` metres high fits.
  frame(width, tall) {
    const vfov = THREE.MathUtils.degToRad(this.camera.fov);
    const hfov = 2 * Math.atan(Math.tan(vfov / 2) * this.freeAspect);
    const dist = Math.max(3.5, (width / 2 + 0.25) / Math.tan(hfov / 2), (tall * 0.75) / Math.tan(vfov / 2));
    const t = this.controls.target;
    t.y = 0.62 * tall;
    const offset = new THREE.Vector3(0.15 * dist, 0.16 * dist, dist).applyAxisAngle(Y, this.heading);
    this.camera.position.copy(t).add(offset);
    this.scene.fog.near = 0.9 * dist;
    this.scene.fog.far = 3 * dist + 10;
  }

  // Figure offsets: the slots turned by the current heading (a row stays side by side as
  // seen from the front of the performer).
  place() {
    const q = new THREE.Quaternion().setFromAxisAngle(Y, this.heading);
    this.rows.flat().forEach((fig) => fig.group.position.copy(fig.slot).applyQuaternion(q));
  }

  // Turn the row and the camera smoothly towards `heading` [rad] (the performer's).
  turnTo(heading, dt) {
    if (!this.turn || heading === null) return;
    let d = heading - this.heading;
    d = Math.atan2(Math.sin(d), Math.cos(d));
    const step = this.snap ? d : d * (1 - Math.exp(-dt * 1.2));
    this.snap = false;
    if (Math.abs(step) < 1e-5) return;
    this.heading += step;
    this.place();
    const t = this.controls.target;
    this.camera.position.sub(t).applyAxisAngle(Y, step).add(t);
    this.placeLights();
  }

  // Move the orbit target (and camera with it) smoothly towards `centre` (scene coordinates,
  // e.g. the mean hips position of the figures).
  followTo(centre, dt) {
    if (!this.follow || !centre) return;
    const goal = new THREE.Vector3(centre.x, this.controls.target.y, centre.z);
    const delta = goal.sub(this.controls.target).multiplyScalar(1 - Math.exp(-dt * 2.5));
    this.controls.target.add(delta);
    this.camera.position.add(delta);
    this.placeLights();
  }

  // The key light keeps its place relative to the view (shadows fall behind, to the right).
  placeLights() {
    const t = this.controls.target;
    this.key.position.copy(t).add(new THREE.Vector3(2.5, 7, 4).applyAxisAngle(Y, this.heading));
    this.key.target.position.copy(t);
    this.floor.position.set(t.x, 0, t.z);
  }

  render() {
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
    this.labels.render(this.scene, this.camera);
    this.unstackLabels();
  }
}
