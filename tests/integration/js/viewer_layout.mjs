// Run the viewer's layout and HUD decisions (clients/web/js/layout.js, hud.js's Stats) in
// node on made-up inputs; prints JSON for tests/integration/test_client_web_layout.py.
//
//   node viewer_layout.mjs

globalThis.window = globalThis; // hud.js publishes window.egonormStats
const web = new URL('../../../clients/web/js/', import.meta.url);
const L = await import(new URL('layout.js', web));
const { Stats } = await import(new URL('hud.js', web));

const palette = {
  contact: L.CONTACT_COLOR,
  avatarHueDistances: L.AVATAR_COLORS.map((c) => L.hueDistance(c, L.CONTACT_COLOR)),
  performerSaturation: L.hueSat(L.PERFORMER_COLOR)[1],
  minHueDistance: L.MIN_HUE_DISTANCE,
  colors: [...L.colorsFor([{ name: 'performer:a', isPerformer: true }, { name: 'x' },
    { name: 'y' }, { name: 'z' }]).entries()],
};

// two performers, one 1.15 m child and two adults each; the second stood 0.84 m to the side
const fig = (height, restX = 0) => ({ height, floor: 0, restX, restZ: 0.2 });
const rows = [[fig(1.7), fig(1.15), fig(1.8)], [fig(1.7, 0.84), fig(1.7, 0.84), fig(1.15, 0.84)]];
const layout = L.rowSlots(rows);
// where each figure's hips end up: slot + its rest position
const hips = layout.slots.map((row, r) => row.map((s, i) => s.x + rows[r][i].restX));

const rects = [
  { left: 100, top: 50, width: 160, height: 40 },
  { left: 200, top: 55, width: 160, height: 40 },   // covers the first
  { left: 600, top: 50, width: 100, height: 40 },   // alone
  { left: 250, top: 52, width: 120, height: 30 },   // covers both of the first two
];
const offsets = L.stagger(rects);
const placed = rects.map((r, i) => ({ ...r, top: r.top - offsets[i] }));
const overlaps = [];
for (let i = 0; i < placed.length; i++) {
  for (let j = i + 1; j < placed.length; j++) {
    const a = placed[i]; const b = placed[j];
    if (a.left < b.left + b.width && b.left < a.left + a.width && a.top < b.top + b.height &&
        b.top < a.top + a.height) overlaps.push([i, j]);
  }
}

// a 120 Hz stream seen by a browser too busy to keep up: for 4 s it takes 60 poses a second
// (the rest queue up), then it catches up at 240 a second
const stats = new Stats();
for (let k = 0; k < 480; k++) {
  const received = k < 240 ? (k * 1000) / 60 : 4000 + ((k - 240) * 1000) / 240;
  stats.onPose({ avatar: 'ogre', seq: k, tIngest: 100 + k / 120, tSend: 100.0005 + k / 120,
    tCapture: null }, received);
}
stats.summarize(5000);
const ogre = stats.public.streams.ogre;

const advice = {
  slow: L.advice({ connected: true, streamFps: 120, renderFps: 15, lateS: 0.001, droppedRecent: 0 }),
  late: L.advice({ connected: true, streamFps: 120, renderFps: 60, lateS: 0.3, droppedRecent: 0 }),
  lost: L.advice({ connected: true, streamFps: 120, renderFps: 60, lateS: 0.01, droppedRecent: 12 }),
  fine: L.advice({ connected: true, streamFps: 60, renderFps: 60, lateS: 0.01, droppedRecent: 0 }),
  idle: L.advice({ connected: true, streamFps: 0, renderFps: 60, lateS: null, droppedRecent: 0 }),
  off: L.advice({ connected: false, streamFps: 0, renderFps: 0, lateS: null, droppedRecent: 0 }),
};

process.stdout.write(JSON.stringify({
  palette, layout, hips, offsets, overlaps,
  stream: { sourceRate: ogre.sourceRate, arrivalRate: ogre.rate, jitterMs: ogre.jitterMs },
  durations: [L.duration(0.0123), L.duration(2.5), L.duration(null)],
  advice,
}));
