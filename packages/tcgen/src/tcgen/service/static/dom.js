// Building the page: elements from data (always as text, never as HTML) and the formats the
// job views share.

/** An element: h("a", {href: "/"}, "text", child, ...); attributes starting with "on" are
 * listeners, `class` and `dataset` are set as such, null children are skipped. */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else el.setAttribute(k === "className" ? "class" : k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

const pad = (x) => String(x).padStart(2, "0");

/** "2026-12-16 14:20:08" in the browser's time zone; the ISO time is in the title. */
export function time(iso) {
  if (!iso) return h("span", { class: "muted" }, "–");
  const d = new Date(iso);
  const text = `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ` +
    `${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
  return h("time", { datetime: iso, title: iso }, text);
}

export function bytes(n) {
  if (n < 1024) return `${n} B`;
  if (n < 1024 ** 2) return `${(n / 1024).toFixed(1)} KB`;
  if (n < 1024 ** 3) return `${(n / 1024 ** 2).toFixed(2)} MB`;
  return `${(n / 1024 ** 3).toFixed(2)} GB`;
}

export function duration(seconds) {
  if (!Number.isFinite(seconds)) return "–";
  const s = Math.round(seconds);
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${pad(s % 60)} s`;
  return `${Math.floor(s / 3600)} h ${pad(Math.floor((s % 3600) / 60))} min`;
}

export function stateBadge(state) {
  return h("span", { class: `state state-${state}`, dataset: { state } }, state);
}

const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);
export const isTerminal = (state) => TERMINAL.has(state);

const RATE_WINDOW_MS = 30000;

/** Samples per second of each job, from the progress the page has seen over the last 30 s
 * (the API reports counts, not rates); before two sightings of a running job, and for a
 * finished one, the average since it started. */
export class Rates {
  constructor() {
    this.seen = new Map(); // job id -> [[ms, done], ...]
  }

  rate(job, now = Date.now()) {
    const done = job.progress.done;
    const started = job.started ? Date.parse(job.started) : null;
    if (job.state !== "running") {
      this.seen.delete(job.id);
      const end = job.finished ? Date.parse(job.finished) : null;
      return started && end && end > started ? (done * 1000) / (end - started) : null;
    }
    const points = this.seen.get(job.id) || [];
    points.push([now, done]);
    while (points.length > 2 && points[0][0] < now - RATE_WINDOW_MS) points.shift();
    this.seen.set(job.id, points);
    const [t0, d0] = points[0];
    if (now - t0 >= 2000 && done > d0) return ((done - d0) * 1000) / (now - t0);
    return started && now > started ? (done * 1000) / (now - started) : null;
  }
}

/** The progress cell: a bar, "done / total", shards, samples per second and time left. */
export function progress(job, rate) {
  const p = job.progress;
  const fraction = p.total ? p.done / p.total : 0;
  const parts = [`${p.done} / ${p.total}`, `${p.shards_done} / ${p.shards_total} shards`];
  if (rate) parts.push(`${rate.toFixed(rate < 10 ? 2 : 1)} samples/s`);
  if (job.state === "running" && rate) parts.push(`${duration((p.total - p.done) / rate)} left`);
  const fill = h("span");
  fill.style.width = `${(100 * fraction).toFixed(1)}%`; // CSSOM: the CSP allows no inline style
  return h(
    "div",
    { class: "progress" },
    h("div", {
      class: `bar bar-${job.state}`,
      role: "progressbar",
      "aria-valuemin": "0",
      "aria-valuemax": String(p.total),
      "aria-valuenow": String(p.done),
    }, fill),
    h("div", { class: "progress-text" }, parts.join(" · ")),
  );
}
