// GET /jobs/<id>: the job's config, its shards (with downloads) and a gallery of its samples,
// which grows as shards are finished (only listed shards are complete, so only their samples
// exist); refreshed once a second until the job has ended.

import { blobURL, getJSON, request, token } from "./api.js";
import { bytes, h, isTerminal, progress, Rates, stateBadge, time } from "./dom.js";
import { cancelJob } from "./jobs.js";

const POLL_MS = 1000;
const GALLERY_PAGE = 24; // samples added per "show more"

function configTable(job) {
  const rows = [
    ["n", job.n], ["shard size", job.shard_size], ["seed", job.seed],
    ...Object.entries(job.config).map(([k, v]) => [k, typeof v === "string" ? v : JSON.stringify(v)]),
    ["generator", job.generator], ["schema version", job.schema_version],
  ];
  return h("dl", { class: "kv", id: "config" },
    rows.map(([k, v]) => h("div", {}, h("dt", {}, k), h("dd", { class: "mono" }, v))));
}

/** A shard's link: a plain download without a token; with one, fetched with the bearer header
 * and handed to the browser as a file (a link cannot send a header). */
function downloadLink(jobId, shard, onError) {
  const href = `/v1/jobs/${jobId}/shards/${encodeURIComponent(shard.name)}`;
  return h("a", {
    href, download: shard.name, class: "download",
    onclick: async (e) => {
      if (!token.get()) return;
      e.preventDefault();
      try {
        const url = await blobURL(href);
        const a = h("a", { href: url, download: shard.name });
        document.body.append(a);
        a.click();
        a.remove();
        setTimeout(() => URL.revokeObjectURL(url), 60000);
      } catch (err) {
        if (!onError(err)) alert(`Could not download ${shard.name}: ${err.message}`);
      }
    },
  }, "download");
}

function shardsTable(jobId, shards, onError) {
  if (!shards.length) return h("p", { class: "muted" }, "No finished shard yet.");
  return h("div", { class: "scroll" }, h("table", { id: "shards" },
    h("thead", {}, h("tr", {}, ["name", "scenes", "samples", "size", "sha256", ""].map((t) => h("th", {}, t)))),
    h("tbody", {}, shards.map((s) => h("tr", { dataset: { name: s.name, sha256: s.sha256 } },
      h("td", { class: "mono" }, s.name),
      h("td", {}, `${s.scenes[0]}–${s.scenes[1]}`),
      h("td", {}, s.count),
      h("td", {}, bytes(s.bytes)),
      h("td", { class: "mono sha" }, s.sha256),
      h("td", {}, downloadLink(jobId, s, onError)))))));
}

/** The labels beside a preview: tool family, the parts, the target pair and its fitness. */
function labelList(labels) {
  const target = labels.pairs.find((p) => p.target);
  return h("dl", { class: "labels" },
    h("dt", {}, "tool"), h("dd", { class: "tool-family" }, `${labels.tool.family} (${labels.tool.source})`),
    h("dt", {}, "parts"), h("dd", { class: "parts" }, labels.parts
      .map((p) => `${p.index}: ${p.family}/${p.source}`).join(", ")),
    h("dt", {}, "target"), h("dd", { class: "target" }, target
      ? `${target.parts.join(" + ")}, fitness ${target.fitness.toFixed(2)}` : "–"));
}

/** The enlarged preview, over the page; Escape or a click closes it. */
function openViewer(src, caption) {
  const close = () => { viewer.remove(); document.removeEventListener("keydown", onKey); };
  const onKey = (e) => { if (e.key === "Escape") close(); };
  const viewer = h("div", { id: "viewer", class: "viewer", role: "dialog", "aria-label": caption,
    onclick: close }, h("img", { src, alt: caption }), h("p", {}, caption));
  document.addEventListener("keydown", onKey);
  document.body.append(viewer);
}

function sampleCard(jobId, index, onError) {
  const caption = `sample ${index}`;
  const img = h("img", { alt: `preview of ${caption}`, class: "preview", width: "640", height: "254" });
  const labels = h("div", { class: "muted" }, "…");
  const card = h("figure", { class: "sample", id: `sample-${index}`, dataset: { index } },
    h("button", { class: "thumb", type: "button", title: "enlarge",
      onclick: () => img.src && openViewer(img.src, caption) }, img),
    h("figcaption", {}, h("strong", {}, caption), labels));
  card.load = async () => {
    try {
      const [url, got] = await Promise.all([
        blobURL(`/v1/jobs/${jobId}/samples/${index}/preview.png`),
        getJSON(`/v1/jobs/${jobId}/samples/${index}`),
      ]);
      img.src = url;
      labels.replaceWith(h("div", {}, h("small", { class: "muted mono" }, got.shard), labelList(got.labels)));
    } catch (err) {
      if (!onError(err)) labels.textContent = err.message;
    }
  };
  return card;
}

class Gallery {
  constructor(jobId, onError) {
    this.jobId = jobId;
    this.onError = onError;
    this.shown = 0;
    this.limit = GALLERY_PAGE;
    this.available = [];
    this.grid = h("div", { class: "gallery", id: "gallery" });
    this.more = h("button", { type: "button", hidden: true,
      onclick: () => { this.limit += GALLERY_PAGE; this.update(this.available); } }, "Show more");
    this.note = h("p", { class: "muted" });
    this.el = h("section", { class: "card" }, h("h2", {}, "Samples"), this.note, this.grid, this.more);
    // previews are drawn on the server: only ask for those scrolled into view
    this.observer = new IntersectionObserver((entries) => {
      for (const e of entries) {
        if (e.isIntersecting) { this.observer.unobserve(e.target); e.target.load(); }
      }
    }, { rootMargin: "200px" });
  }

  /** Add cards for newly finished samples (scene indices, in order). */
  update(indices) {
    this.available = indices;
    while (this.shown < Math.min(indices.length, this.limit)) {
      const card = sampleCard(this.jobId, indices[this.shown++], this.onError);
      this.grid.append(card);
      this.observer.observe(card);
    }
    this.more.hidden = this.shown >= indices.length;
    this.note.textContent = indices.length
      ? `${indices.length} sample${indices.length === 1 ? "" : "s"} in finished shards` +
        (this.shown < indices.length ? `, ${this.shown} shown` : "")
      : "Samples appear here as their shards are finished.";
  }

  stop() { this.observer.disconnect(); }
}

export function jobView(main, jobId, onError) {
  const rates = new Rates();
  const head = h("div");
  const shardsBox = h("div");
  const gallery = new Gallery(jobId, onError);
  let shardNames = "";
  let timer = null;
  let stopped = false;

  function header(job) {
    const cancel = isTerminal(job.state) ? null : h("button", {
      class: "danger", type: "button", id: "cancel", disabled: job.cancel_requested,
      onclick: async () => { if (await cancelJob(job.id, onError)) refresh(); },
    }, job.cancel_requested ? "cancelling…" : "Cancel job");
    return h("section", { class: "card", id: "job", dataset: { state: job.state } },
      h("p", {}, h("a", { href: "/" }, "← all jobs")),
      h("h2", {}, "Job ", h("span", { class: "mono" }, job.id), " ", stateBadge(job.state), " ", cancel),
      progress(job, rates.rate(job)),
      h("p", { class: "times" }, "created ", time(job.created), " · started ", time(job.started),
        " · finished ", time(job.finished)),
      job.error ? h("pre", { class: "error", id: "job-error" }, job.error) : null,
      h("h3", {}, "Config"), configTable(job));
  }

  async function refresh() {
    if (stopped) return;
    clearTimeout(timer);
    try {
      const [job, shards] = await Promise.all([
        getJSON(`/v1/jobs/${jobId}`), getJSON(`/v1/jobs/${jobId}/shards`),
      ]);
      if (stopped) return;
      if (!main.contains(head)) {
        document.title = `tcgen job ${jobId}`;
        main.replaceChildren(head, h("section", { class: "card" }, h("h2", {}, "Shards"), shardsBox), gallery.el);
      }
      head.replaceChildren(header(job));
      const names = shards.map((s) => s.name).join();
      if (names !== shardNames) {
        shardNames = names;
        shardsBox.replaceChildren(shardsTable(jobId, shards, onError));
        const indices = shards.flatMap((s) =>
          Array.from({ length: s.scenes[1] - s.scenes[0] + 1 }, (_, i) => s.scenes[0] + i));
        gallery.update(indices);
      }
      if (isTerminal(job.state)) return; // nothing more will change
    } catch (err) {
      if (onError(err)) return;
      main.replaceChildren(h("section", { class: "card" }, h("p", { class: "error", role: "alert" }, err.message),
        h("p", {}, h("a", { href: "/" }, "← all jobs"))));
      if (err.status === 404) return;
    }
    if (!stopped) timer = setTimeout(refresh, POLL_MS);
  }

  refresh();
  return { stop() { stopped = true; clearTimeout(timer); gallery.stop(); } };
}
