// The egonorm viewer: wires the connection, the figures, the stage, the HUD and the panel.
// Poses are applied once per rendered frame (the latest pose of each stream wins).

import * as THREE from 'three';
import { fetchAvatarIndex, loadAvatarModel } from './avatar_model.js';
import { Connection, serverUrl } from './connection.js';
import { Figure } from './figure.js';
import { Hud, Stats } from './hud.js';
import { colorsFor } from './layout.js';
import { Panel } from './panel.js';
import { Stage } from './stage.js';

const HUD_INTERVAL_MS = 250;

const stats = new Stats();
window.addEventListener('error', (ev) => stats.error(ev.error ?? ev.message));
window.addEventListener('unhandledrejection', (ev) => stats.error(ev.reason));

const hud = new Hud(document.getElementById('hud'), stats);
let stage;
try {
  stage = new Stage(document.getElementById('stage'));
} catch (err) {
  stats.error(err);
  document.getElementById('stage').innerHTML =
    '<p class="fatal">This browser cannot draw WebGL, so the viewer cannot run.</p>';
}

const figures = new Map();
const visible = new Set();
const view = { bodies: true, skeletons: true, labels: true, avatarMesh: true };
let paused = false; // poses keep being received and counted, but the figures hold still
let connection;

const panel = new Panel(document.getElementById('panel'), {
  views: [['bodies', 'bodies', true], ['avatarMesh', 'avatar mesh (VRM/glTF)', true],
    ['skeletons', 'skeletons', true],
    ['labels', 'labels', true], ['follow', 'camera follows', true],
    ['turn', 'turn with the performer', true], ['paused', 'pause (space)', false]],
  onChoose: (names) => choose(names),
  onView: (key, on) => {
    if (key === 'paused') { setPaused(on); return; }
    if (key === 'follow' || key === 'turn') {
      if (stage) stage[key] = on;
      return;
    }
    view[key] = on;
    figures.forEach(applyView);
  },
});

function setPaused(on) {
  paused = on;
  if (on) figures.forEach((f) => f.setPose(null)); // hold the pose shown now
  stats.public.paused = on;
  panel.setView('paused', on);
}

window.addEventListener('keydown', (ev) => {
  if (ev.code === 'Space' && !(ev.target instanceof HTMLInputElement)) {
    ev.preventDefault();
    setPaused(!paused);
  }
});

// A handle for the browser console and tests.
window.egonormViewer = { figures, setPaused, get stage() { return stage; } };

function applyView(fig) {
  const shown = visible.has(fig.info.name);
  fig.group.visible = shown;
  // an avatar read from a VRM/glTF file shows its own mesh or the body model (a toggle)
  fig.body.visible = view.bodies && !(fig.model && view.avatarMesh);
  if (fig.model) fig.model.root.visible = view.bodies && view.avatarMesh;
  fig.skeleton.visible = view.skeletons;
  fig.label.visible = view.labels;
}

// One row per performer: the performer, then its avatars (avatars of unknown performers last).
function rowsOf(streams) {
  const rows = new Map();
  for (const s of streams.filter((x) => x.isPerformer)) rows.set(s.performer, [s]);
  for (const s of streams.filter((x) => !x.isPerformer)) {
    if (!rows.has(s.performer)) rows.set(s.performer, []);
    rows.get(s.performer).push(s);
  }
  return [...rows.values()];
}

function onHello(hello) {
  const p = stats.public;
  p.hellos += 1;
  p.server = hello.server;
  p.avatars = hello.streams.map((s) => s.name);
  figures.forEach((f) => f.dispose());
  figures.clear();
  const colors = colorsFor(hello.streams);
  panel.setStreams(hello.streams, colors);
  if (!stage) return;
  const rows = rowsOf(hello.streams).map((row) => row.map((s) => {
    const fig = new Figure(s, colors.get(s.name));
    figures.set(s.name, fig);
    stage.scene.add(fig.group);
    return fig;
  }));
  stage.layout(rows);
  choose(panel.chosen());
  attachModels();
}

// Load the model files of the avatars that have one and attach them to their figures.
async function attachModels() {
  let index;
  try {
    index = await fetchAvatarIndex(window.location);
  } catch (err) {
    stats.error(err);
    return;
  }
  stats.public.models = stats.public.models ?? {};
  for (const [name, entry] of Object.entries(index)) {
    const fig = figures.get(name);
    if (!fig) continue;
    stats.public.models[name] = 'loading';
    try {
      const model = await loadAvatarModel(entry, window.location);
      if (figures.get(name) !== fig) { model.dispose(); continue; } // a newer hello came
      fig.attachModel(model);
      applyView(fig);
      stats.public.models[name] = 'loaded';
    } catch (err) {
      stats.public.models[name] = `error: ${err?.message ?? err}`;
      stats.error(err);
    }
  }
}

// Show and subscribe to these streams (sent after every hello too: it asks for bundles).
function choose(names) {
  visible.clear();
  names.forEach((n) => visible.add(n));
  figures.forEach(applyView);
  stats.public.subscribed = [...names];
  if (connection) connection.subscribe(names);
}

function onPose(pose, receivedMs) {
  stats.onPose(pose, receivedMs);
  const fig = figures.get(pose.avatar);
  if (fig && visible.has(pose.avatar) && !paused) fig.setPose(pose);
}

connection = new Connection(serverUrl(window.location), {
  onHello,
  onPose,
  onError: (err) => stats.error(err),
  onStatus: (text, state) => {
    hud.setStatus(`${text}`, state);
    if (state === 'connected' && !stats.public.connected) stats.onConnect();
    stats.public.connected = state === 'connected';
    stats.public.connections = connection?.connections ?? 0;
  },
});
stats.public.url = connection.url;

let lastFrame = performance.now();
let lastHud = 0;
const centre = new THREE.Vector3();
const tmp = new THREE.Vector3();

// A slow frame (software WebGL, a weak GPU) is followed by a pause of half its length, so
// that rendering never starves the WebSocket handler (its messages would queue up in the
// browser and arrive ever later).
function schedule(renderMs) {
  if (renderMs > 20) setTimeout(() => requestAnimationFrame(frame), renderMs / 2);
  else requestAnimationFrame(frame);
}

function frame(now) {
  const dt = Math.min(0.5, (now - lastFrame) / 1000);
  lastFrame = now;
  let changed = false;
  for (const fig of figures.values()) {
    try {
      changed = fig.update() || changed;
    } catch (err) {
      stats.error(err);
    }
  }
  const shown = [...figures.values()].filter((f) => f.group.visible);
  if (stage) {
    if (shown.length) {
      const lead = shown.find((f) => f.info.isPerformer) ?? shown[0];
      stage.turnTo(lead.facing(), dt);
      centre.set(0, 0, 0);
      shown.forEach((f) => centre.add(f.anchor(tmp)));
      stage.followTo(centre.divideScalar(shown.length), dt);
    }
    stage.render();
  }
  stats.public.contacts = Object.fromEntries([...figures].map(([n, f]) => [n, f.contacts]));
  stats.onRender(now, changed);
  if (now - lastHud > HUD_INTERVAL_MS) {
    lastHud = now;
    hud.render(now, visible);
  }
  schedule(performance.now() - now);
}
requestAnimationFrame(frame);
