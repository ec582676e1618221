// The live page's samples layer: what changes with every sample (the probe path, the
// samples, the batch's tour, the robot's position), drawn on a canvas over each map's plot
// area. The page runs it in a worker that owns the canvases (OffscreenCanvas) and the
// event stream, so the maps' redraws on the page's thread never delay a sample: the
// worker draws it in its next animation frame and the compositor shows it. Where a browser
// has no OffscreenCanvas the page runs the same layer on its own thread.
"use strict";

const PalpateLayer = (() => {
  // A figure's plot area, as the page measured it: offsets and lengths in CSS pixels,
  // the axis ranges (mm), the figure's size, and the legend entries switched off.
  function mapper(f) {
    const sx = f.w / (f.xr[1] - f.xr[0]), sy = f.h / (f.yr[1] - f.yr[0]);
    return { px: (x) => f.x0 + (x - f.xr[0]) * sx, py: (y) => f.y0 + (f.yr[1] - y) * sy };
  }

  function dots(g, m, u, v, size, color) {
    const r = size / 2;
    for (let i = 0; i < u.length; i++) {
      g.fillStyle = typeof color === "function" ? color(i) : color;
      g.beginPath(); g.arc(m.px(u[i]), m.py(v[i]), r, 0, 2 * Math.PI); g.fill();
    }
  }

  function polyline(g, m, x, y) {
    g.beginPath();
    for (let i = 0; i < x.length; i++) { if (i) g.lineTo(m.px(x[i]), m.py(y[i])); else g.moveTo(m.px(x[i]), m.py(y[i])); }
    g.stroke();
  }

  function cross(g, x, y, size) {  // plotly's "cross" marker symbol, magenta with a white edge
    const a = 0.4 * size / 2, b = 1.2 * size / 2;
    g.beginPath(); g.moveTo(x + b, y + a);
    for (const [dx, dy] of [[a, a], [a, b], [-a, b], [-a, a], [-b, a], [-b, -a], [-a, -a], [-a, -b], [a, -b], [a, -a], [b, -a]]) g.lineTo(x + dx, y + dy);
    g.closePath(); g.fillStyle = "#ff00ff"; g.fill(); g.lineWidth = 1; g.strokeStyle = "#fff"; g.stroke();
  }

  // canvases: {map, sigma} (canvas or OffscreenCanvas); onDrawn(n, wallMs, drawMs) once the
  // frame showing the first n samples was painted.
  function Layer(canvases, onDrawn) {
    let snap = null, plan = null, queued = false, nDrawn = -1;
    const frames = {};
    const raf = typeof requestAnimationFrame === "function" ? (fn) => requestAnimationFrame(fn) : (fn) => setTimeout(fn, 16);

    function surface(id) {
      const c = canvases[id], f = frames[id];
      if (!c || !f) return null;
      const w = Math.round(f.cssW * f.dpr), h = Math.round(f.cssH * f.dpr);
      if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
      const g = c.getContext("2d");
      g.setTransform(f.dpr, 0, 0, f.dpr, 0, 0);
      g.clearRect(0, 0, f.cssW, f.cssH);
      g.save(); g.beginPath(); g.rect(f.x0, f.y0, f.w, f.h); g.clip();
      return g;
    }

    function draw() {
      const sm = (snap && snap.samples) || { u: [], v: [], valid: [] };
      const f = frames.map, g = surface("map");
      if (g) {
        const m = mapper(f), off = f.hidden || [];
        if (!off.includes("path")) { g.strokeStyle = "rgba(20,20,20,0.45)"; g.lineWidth = 1; polyline(g, m, sm.u, sm.v); }
        if (!off.includes("samples")) dots(g, m, sm.u, sm.v, 3, (i) => sm.valid[i] ? "#111" : "#e67e22");
        if (plan && !off.includes("tour")) {
          const px = plan.points_mm.map((p) => p[0]), py = plan.points_mm.map((p) => p[1]);
          if (plan.start_mm) { px.unshift(plan.start_mm[0]); py.unshift(plan.start_mm[1]); }
          g.strokeStyle = "#00e5ff"; g.lineWidth = 1.5; g.setLineDash([9, 9]); polyline(g, m, px, py); g.setLineDash([]);
          for (let i = 0; i < px.length; i++) { g.beginPath(); g.arc(m.px(px[i]), m.py(py[i]), 3.5, 0, 2 * Math.PI); g.stroke(); }
        }
        if (snap && snap.position && !off.includes("robot")) cross(g, m.px(snap.position.u_mm), m.py(snap.position.v_mm), 13);
        g.restore();
      }
      const fs = frames.sigma, gs = surface("sigma");
      if (gs) {
        if (!(fs.hidden || []).includes("samples")) dots(gs, mapper(fs), sm.u, sm.v, 2.5, "#fff");
        gs.restore();
      }
      return Boolean(g);
    }

    function schedule() {
      if (queued) return;
      queued = true;
      raf(() => {
        queued = false;
        const n = snap ? snap.n : 0, t0 = performance.now();
        if (!draw() || n === nDrawn) return;  // no plot area yet, or the same samples again
        nDrawn = n;
        const ms = performance.now() - t0;
        raf(() => onDrawn(n, Date.now(), ms));  // this frame was painted: the sample is on screen
      });
    }

    return {
      snapshot(s) { if (s && s.session) { snap = s; schedule(); } },
      model(j) { plan = (j && j.plan) || null; schedule(); },
      frame(id, f) { frames[id] = f; schedule(); },
    };
  }

  return { Layer };
})();

if (typeof WorkerGlobalScope !== "undefined" && self instanceof WorkerGlobalScope) {
  // The worker: {canvases, events} starts the layer and the event stream (each event is
  // passed on to the page as it came); {frame: {id, ...}} is a figure's new plot area.
  let layer = null;
  self.onmessage = (e) => {
    const d = e.data;
    if (d.canvases && !layer) {
      layer = PalpateLayer.Layer(d.canvases, (n, t, ms) => self.postMessage({ drawn: [n, t, ms] }));
      const es = new EventSource(d.events);
      es.addEventListener("open", () => self.postMessage({ kind: "open" }));
      es.addEventListener("error", () => self.postMessage({ kind: "error" }));
      es.addEventListener("snapshot", (ev) => {
        const t = Date.now(), s = JSON.parse(ev.data);
        self.postMessage({ kind: "snapshot", data: ev.data, n: s.n, t });
        layer.snapshot(s);
      });
      es.addEventListener("model", (ev) => {
        self.postMessage({ kind: "model", data: ev.data });
        layer.model(JSON.parse(ev.data));
      });
    } else if (d.frame && layer) {
      layer.frame(d.frame.id, d.frame);
    }
  };
}
