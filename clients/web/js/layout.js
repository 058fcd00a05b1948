// The viewer's layout and HUD decisions as plain functions (no three.js, no DOM), so that
// node runs them in the tests: the colours, where each performer's row stands, how labels
// make room for each other, and what the HUD tells the user.

// The contact highlight (touched body regions, the touching hand, the label's contact
// lines). No figure colour comes near it: every avatar colour is at least
// MIN_HUE_DISTANCE degrees of hue away, and the performer's colour is a pale grey.
export const CONTACT_COLOR = '#ffb347';
export const PERFORMER_COLOR = '#c9d2e3';
export const AVATAR_COLORS = ['#3fc1b0', '#5aa9e6', '#9b7bff', '#8fd16a', '#ff8fb1', '#7ad3f0',
  '#d7a6ff'];
export const MIN_HUE_DISTANCE = 40;

// Hue [deg, 0..360) and saturation [0..1] of '#rrggbb'.
export function hueSat(hex) {
  const n = parseInt(hex.slice(1), 16);
  const [r, g, b] = [(n >> 16) & 255, (n >> 8) & 255, n & 255].map((v) => v / 255);
  const max = Math.max(r, g, b);
  const d = max - Math.min(r, g, b);
  let h = 0;
  if (d > 0) {
    if (max === r) h = ((g - b) / d) % 6;
    else if (max === g) h = (b - r) / d + 2;
    else h = (r - g) / d + 4;
  }
  return [(h * 60 + 360) % 360, max === 0 ? 0 : d / max];
}

export function hueDistance(a, b) {
  const d = Math.abs(hueSat(a)[0] - hueSat(b)[0]) % 360;
  return Math.min(d, 360 - d);
}

// Stream name -> colour: performers pale grey, avatars from the palette in order.
export function colorsFor(streams) {
  const colors = new Map();
  let k = 0;
  for (const s of streams) {
    colors.set(s.name, s.isPerformer ? PERFORMER_COLOR : AVATAR_COLORS[k++ % AVATAR_COLORS.length]);
  }
  return colors;
}

// Where each figure stands. `rows`: one array per performer (the performer, then its
// avatars) of {height, floor, restX, restZ} (metres; rest* = the hips in its rest pose).
// Rows stand side by side along X, a gap between them, every figure on the floor and
// centred on its own rest position, so performers who calibrated at different places of
// the capture volume still get a row each. Returns {slots: rows of {x, y, z}, width, tall}.
export function rowSlots(rows) {
  const all = rows.flat();
  const tall = Math.max(1.2, ...all.map((f) => f.height));
  const spacing = 0.9 * tall;
  const gap = 1.4 * spacing;
  const widths = rows.map((r) => Math.max(0, r.length - 1) * spacing);
  const width = widths.reduce((a, b) => a + b, 0) + gap * Math.max(0, rows.length - 1);
  let start = -width / 2;
  const slots = rows.map((row, r) => {
    const out = row.map((f, i) => ({ x: start + i * spacing - f.restX, y: -f.floor, z: -f.restZ }));
    start += widths[r] + gap;
    return out;
  });
  return { slots, width: Math.max(width, spacing), tall };
}

// Labels that would overlap on screen move up until they do not. `rects`: the labels'
// boxes {left, top, width, height} (pixels) where they would be drawn without offsets.
// Returns the upward offset [px] of each, in the input order: a label is moved only by
// the labels to its left that it would cover.
export function stagger(rects, pad = 4) {
  const order = rects.map((r, i) => i).sort((a, b) => rects[a].left - rects[b].left);
  const placed = [];
  const offsets = new Array(rects.length).fill(0);
  for (const i of order) {
    const r = rects[i];
    let off = 0;
    for (let moved = true; moved;) {
      moved = false;
      for (const p of placed) {
        const overlapX = r.left < p.left + p.width + pad && p.left < r.left + r.width + pad;
        const top = r.top - off;
        const overlapY = top < p.top + p.height + pad && p.top < top + r.height + pad;
        if (overlapX && overlapY) {
          off = Math.max(off, r.top + r.height + pad - p.top);
          moved = true;
        }
      }
    }
    offsets[i] = off;
    placed.push({ left: r.left, top: r.top - off, width: r.width, height: r.height });
  }
  return offsets;
}

// Frames per second of a stream at the source, from the server's clock: (seq, tIngest)
// samples, oldest first. Bursts of poses that queued in the browser do not raise it.
export function sourceRate(samples) {
  if (samples.length < 2) return 0;
  const a = samples[0];
  const b = samples[samples.length - 1];
  const dt = b.tIngest - a.tIngest;
  return dt > 0 ? (b.seq - a.seq) / dt : 0;
}

// "120 ms", "2.5 s", "–".
export function duration(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return '–';
  return seconds < 1 ? `${(seconds * 1000).toFixed(0)} ms` : `${seconds.toFixed(1)} s`;
}

export const LATE_S = 0.1;
export const DISPLAY_HZ = 60;

// The HUD's verdict: what, if anything, the user should do. `s`: {streamFps, renderFps,
// lateS (how much later than the quickest pose they arrive), droppedRecent (frames lost
// upstream in the last few seconds), connected}.
export function advice(s) {
  if (!s.connected) return { level: 'bad', text: 'not connected: is the server running?' };
  if (!(s.streamFps > 0)) return { level: 'warn', text: 'no poses: is the performer\'s source sending?' };
  // a display refreshes at 60 Hz or more: drawing 60 of 120 fps is normal, 30 is not
  if (s.renderFps > 0 && s.renderFps < 0.8 * Math.min(s.streamFps, DISPLAY_HZ)) {
    return { level: 'warn', text: `rendering slower than the stream (${s.renderFps.toFixed(0)} of ` +
      `${s.streamFps.toFixed(0)} fps): poses are skipped here only; hide bodies or close other tabs` };
  }
  if (s.lateS !== null && s.lateS > LATE_S) {
    return { level: 'warn', text: `poses arrive ${duration(s.lateS)} late: this browser or the ` +
      'network is busy' };
  }
  if (s.droppedRecent > 0) {
    return { level: 'warn', text: `${s.droppedRecent} frames lost upstream in the last seconds ` +
      '(server or network overloaded)' };
  }
  return { level: 'ok', text: 'every pose on time' };
}
