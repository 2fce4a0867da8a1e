// Interactive plots of a submission from its JSON score (the same file the "JSON score" link serves):
// APE and RPE over time and over travelled distance, per-axis error, and the top view. Drag to zoom,
// double-click to reset, hover for values. Without JavaScript the server-rendered SVG plots stay.
(function () {
  "use strict";
  const root = document.getElementById("plots");
  if (!root || typeof uPlot === "undefined") return;

  function pathLength(points) {
    const out = new Array(points.length).fill(0);
    for (let i = 1; i < points.length; i++) {
      const a = points[i - 1], b = points[i];
      out[i] = out[i - 1] + Math.hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
    }
    return out;
  }

  function width(el) {  // measured before the box is cleared; the grid cell decides it
    return Math.max(260, Math.min(Math.floor(el.getBoundingClientRect().width) - 12, 900));
  }

  function plot(id, title, xLabel, series, data, extra) {
    const el = document.getElementById(id);
    if (!el) return null;
    const w = width(el);
    el.innerHTML = "";
    const opts = Object.assign({
      title: title, width: w, height: 240,
      scales: { x: { time: false } },
      axes: [{ label: xLabel }, { label: series[0].unit || "m" }],
      series: [{ label: xLabel }].concat(series.map((s) => ({ label: s.label, stroke: s.stroke, width: 1.4,
        points: { show: false }, value: (u, v) => (v === null || v === undefined ? "–" : v.toFixed(4)) }))),
      cursor: { drag: { x: true, y: true, uni: 20 } },
    }, extra || {});
    const chart = new uPlot(opts, data, el);
    el.dataset.ready = "1";
    return chart;
  }

  function topView(id, ref, est) {
    // uPlot's x must be increasing in its default mode, so the path (x not monotonic) uses mode 2.
    const el = document.getElementById(id);
    if (!el) return null;
    const size = width(el);
    el.innerHTML = "";
    const line = uPlot.paths.linear();
    const xs = ref.map((p) => p[0]).concat(est.map((p) => p[0]));
    const ys = ref.map((p) => p[1]).concat(est.map((p) => p[1]));
    const cx = (Math.min(...xs) + Math.max(...xs)) / 2, cy = (Math.min(...ys) + Math.max(...ys)) / 2;
    const half = Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys)) / 2 * 1.05 + 0.1;
    const h = Math.min(size, 480);
    const aspect = size / h;  // equal metres per pixel on both axes
    const opts = {
      title: "Top view (x–y, m)", mode: 2, width: size, height: h,
      scales: { x: { time: false, range: [cx - half * aspect, cx + half * aspect] }, y: { range: [cy - half, cy + half] } },
      axes: [{ label: "x (m)" }, { label: "y (m)" }],
      series: [{}, { label: "ground truth", stroke: "#2c4a9a", width: 1.5, paths: line, points: { show: false } },
        { label: "estimate (aligned)", stroke: "#d1495b", width: 1.5, paths: line, points: { show: false } }],
      cursor: { drag: { x: true, y: true, uni: 20 } },
    };
    const data = [null, [ref.map((p) => p[0]), ref.map((p) => p[1])], [est.map((p) => p[0]), est.map((p) => p[1])]];
    const chart = new uPlot(opts, data, el);
    el.dataset.ready = "1";
    return chart;
  }

  fetch(root.dataset.score, { headers: { Accept: "application/json" } })
    .then((r) => (r.ok ? r.json() : Promise.reject(new Error("score: HTTP " + r.status))))
    .then((score) => {
      if (!score.errors || !score.errors.length) return;
      root.classList.add("interactive");  // boxes shown (and SVG fallbacks hidden) before they are measured
      const t0 = score.stamps[0];
      const t = score.stamps.map((s) => s - t0);
      const dist = pathLength(score.ref_positions);
      plot("ape-time", "APE over time", "time (s)", [{ label: "APE", stroke: "#d1495b" }], [t, score.errors]);
      plot("ape-distance", "APE over distance", "distance travelled (m)", [{ label: "APE", stroke: "#d1495b" }],
        [dist, score.errors]);
      const axes = [0, 1, 2].map((k) => score.est_positions.map((p, i) => p[k] - score.ref_positions[i][k]));
      plot("axis-error", "Per-axis error (estimate − ground truth)", "time (s)",
        [{ label: "x", stroke: "#e55" }, { label: "y", stroke: "#3a3" }, { label: "z", stroke: "#59f" }], [t].concat(axes));
      const rpe = score.rpe;
      if (rpe && rpe.errors && rpe.errors.length) {
        const rt = rpe.stamps.map((s) => s - t0);
        const ends = rpe.pair_index[1];
        const rd = ends.map((j) => dist[Math.min(j, dist.length - 1)]);
        plot("rpe-time", "RPE per 1 m of path over time", "time (s)", [{ label: "RPE", stroke: "#7b4fb3" }], [rt, rpe.errors]);
        plot("rpe-distance", "RPE per 1 m of path over distance", "distance travelled (m)",
          [{ label: "RPE", stroke: "#7b4fb3" }], [rd, rpe.errors]);
      } else {
        ["rpe-time", "rpe-distance"].forEach((id) => {
          const el = document.getElementById(id);
          if (el) el.textContent = "No RPE: the path is shorter than one 1 m pair (or the submission predates RPE; re-score it).";
        });
      }
      topView("top-view", score.ref_positions, score.est_positions);
    })
    .catch((e) => { root.insertAdjacentHTML("afterbegin", '<p class="error">' + e.message + "</p>"); });
})();
