// Statistics and the heads-up display.
//
// Clocks: t_ingest, t_retarget and t_send are on the server's monotonic clock; the browser's
// performance.now() has another epoch, so the two cannot be subtracted. Shown instead:
// - server latency = t_send - t_ingest (exact, one clock);
// - late by = (arrival - t_send) minus its smallest value since the connection opened: how
//   much later than the quickest message a pose arrived (network + browser queueing, an
//   offset-free measure);
// - stream rate = frames per second at the source, from seq and t_ingest (server clock), so
//   poses that queued in a busy browser and arrive in a burst do not inflate it;
// - capture → send = t_send - t_capture, only when t_capture is on the server's clock
//   (a BVH replay stamps its frames so; real mocap senders use their own clock).
// Dropped frames are gaps in each stream's seq; a seq going back is a restart.
// The HUD ends with one line of advice (layout.js `advice`): what the user can act on.
//
// Everything is also published as `window.egonormStats` (used by the browser test).

import { advice, duration, sourceRate } from './layout.js';

const RATE_WINDOW_MS = 2000;
const DROP_WINDOW_MS = 10000;

export class Stats {
  constructor() {
    this.public = {
      connected: false, connections: 0, hellos: 0, server: '', url: '',
      framesReceived: 0, avatars: [], subscribed: [], lastSeq: {}, dropped: 0,
      streams: {}, renderFps: 0, rendered: 0, errors: [], contacts: {}, paused: false,
    };
    window.egonormStats = this.public;
    this.minDelay = Infinity;
    this.streams = new Map();
    this.frameTimes = [];
    this.drops = []; // [time ms, frames] of recent gaps
  }

  // A new connection: arrival delays are measured afresh (another route, another queue).
  onConnect() {
    this.minDelay = Infinity;
    for (const s of this.streams.values()) { s.jitter = null; s.samples = []; }
  }

  stream(name) {
    if (!this.streams.has(name)) {
      this.streams.set(name, { received: 0, lastSeq: null, dropped: 0, restarts: 0,
        arrivals: [], samples: [], serverLatency: null, jitter: null, captureToSend: null });
    }
    return this.streams.get(name);
  }

  onPose(pose, receivedMs) {
    const s = this.stream(pose.avatar);
    if (s.lastSeq !== null) {
      if (pose.seq <= s.lastSeq) {
        s.restarts += 1;
        s.samples = [];
      } else if (pose.seq > s.lastSeq + 1) {
        s.dropped += pose.seq - s.lastSeq - 1;
        this.drops.push([receivedMs, pose.seq - s.lastSeq - 1]);
      }
    }
    s.lastSeq = pose.seq;
    s.received += 1;
    s.arrivals.push(receivedMs);
    while (s.arrivals.length && receivedMs - s.arrivals[0] > RATE_WINDOW_MS) s.arrivals.shift();
    if (pose.tIngest !== null) {
      s.samples.push({ seq: pose.seq, tIngest: pose.tIngest });
      while (s.samples.length > 2 && pose.tIngest - s.samples[0].tIngest > RATE_WINDOW_MS / 1000) {
        s.samples.shift();
      }
    }
    const ewma = (old, x) => (x === null ? old : old === null ? x : old + 0.1 * (x - old));
    if (pose.tSend !== null) {
      if (pose.tIngest !== null) s.serverLatency = ewma(s.serverLatency, pose.tSend - pose.tIngest);
      const delay = receivedMs / 1000 - pose.tSend;
      this.minDelay = Math.min(this.minDelay, delay);
      s.jitter = ewma(s.jitter, delay - this.minDelay);
      const c2s = pose.tCapture === null ? null : pose.tSend - pose.tCapture;
      s.captureToSend = c2s !== null && c2s >= 0 && c2s < 5 ? ewma(s.captureToSend, c2s) : null;
    }
    const p = this.public;
    p.framesReceived += 1;
    p.lastSeq[pose.avatar] = pose.seq;
  }

  onRender(nowMs, changed) {
    this.frameTimes.push(nowMs);
    while (this.frameTimes.length && nowMs - this.frameTimes[0] > 1000) this.frameTimes.shift();
    if (changed) this.public.rendered += 1;
  }

  error(err) {
    const text = String(err?.message ?? err);
    this.public.errors.push(text);
    if (this.public.errors.length > 50) this.public.errors.shift();
    console.warn('egonorm viewer:', text);
  }

  // Refresh the derived numbers of window.egonormStats.
  summarize(nowMs) {
    const p = this.public;
    let dropped = 0;
    for (const [name, s] of this.streams) {
      dropped += s.dropped;
      const a = s.arrivals.filter((t) => nowMs - t <= RATE_WINDOW_MS);
      const span = a.length > 1 ? Math.max(nowMs - a[0], a[a.length - 1] - a[0]) : 0;
      p.streams[name] = { received: s.received, lastSeq: s.lastSeq, dropped: s.dropped,
        restarts: s.restarts, rate: span > 0 ? ((a.length - 1) * 1000) / span : 0,
        sourceRate: sourceRate(s.samples),
        serverLatencyMs: s.serverLatency === null ? null : s.serverLatency * 1000,
        jitterMs: s.jitter === null ? null : s.jitter * 1000 };
    }
    p.dropped = dropped;
    while (this.drops.length && nowMs - this.drops[0][0] > DROP_WINDOW_MS) this.drops.shift();
    p.droppedRecent = this.drops.reduce((n, d) => n + d[1], 0);
    const f = this.frameTimes;
    p.renderFps = f.length > 1 ? ((f.length - 1) * 1000) / (f[f.length - 1] - f[0]) : 0;
  }
}

const mean = (xs) => {
  const v = xs.filter((x) => x !== null && x !== undefined);
  return v.length ? v.reduce((a, b) => a + b, 0) / v.length : null;
};

export class Hud {
  constructor(el, stats) {
    this.el = el;
    this.stats = stats;
    this.status = { text: 'connecting…', state: 'connecting' };
  }

  setStatus(text, state) {
    this.status = { text, state };
  }

  // visible: names of the streams currently shown
  render(nowMs, visible) {
    const st = this.stats;
    st.summarize(nowMs);
    const p = st.public;
    const shown = [...st.streams].filter(([n]) => visible.has(n)).map(([, s]) => s);
    const rates = [...visible].map((n) => p.streams[n]?.sourceRate ?? 0).filter((r) => r > 0);
    const streamFps = rates.length ? Math.max(...rates) : 0;
    const late = mean(shown.map((s) => s.jitter));
    const c2s = mean(shown.map((s) => s.captureToSend));
    const rows = [
      ['stream', `${streamFps.toFixed(0)} fps`],
      ['drawn', `${p.renderFps.toFixed(0)} fps`],
      ['server latency', duration(mean(shown.map((s) => s.serverLatency)))],
      ['late by', duration(late)],
    ];
    if (c2s !== null) rows.push(['capture → send', duration(c2s)]);
    rows.push(['dropped', `${p.dropped} frames`]);
    if (p.errors.length) rows.push(['errors', String(p.errors.length)]);
    const verdict = advice({ connected: this.status.state === 'connected', streamFps,
      renderFps: p.renderFps, lateS: late, droppedRecent: p.droppedRecent ?? 0 });
    p.advice = verdict.text;
    this.el.innerHTML = '';
    const head = document.createElement('div');
    head.className = `hud-status ${this.status.state}`;
    head.textContent = this.status.text;
    this.el.append(head);
    for (const [k, v] of rows) {
      const row = document.createElement('div');
      row.className = 'hud-row';
      const key = document.createElement('span');
      key.textContent = k;
      const val = document.createElement('b');
      val.textContent = v;
      row.append(key, val);
      this.el.append(row);
    }
    const note = document.createElement('div');
    note.className = `hud-advice ${verdict.level}`;
    note.textContent = verdict.text;
    this.el.append(note);
  }
}
