// GET /: the submit form and every job, refreshed once a second while the page is open.

import { ApiError, getJSON, request } from "./api.js";
import { h, isTerminal, progress, Rates, stateBadge, time } from "./dom.js";

const POLL_MS = 1000;
// form field -> the API field its errors name
const FIELDS = {
  n: "n", shard_size: "shard_size", seed: "seed",
  resolution: "config.resolution", noise: "config.noise", parts: "config.parts",
};

/** A value as JSON text: what looks like a JSON number goes as one, digits unchanged (a seed
 * may exceed what a JS number holds), anything else as a string, for the API to judge. */
function jsonValue(text) {
  return /^-?\d+(\.\d+)?([eE][+-]?\d+)?$/.test(text) ? text : JSON.stringify(text);
}

function field(name, label, input, help) {
  input.id = `f-${name}`;
  input.name = name;
  return h(
    "div",
    { class: "field" },
    h("label", { for: input.id }, label),
    input,
    help ? h("small", { class: "muted" }, help) : null,
    h("small", { class: "error field-error", id: `e-${name}`, role: "alert" }),
  );
}

function submitForm(onSubmitted, onError) {
  const text = (placeholder, value = "") =>
    h("input", { type: "text", inputmode: "numeric", placeholder, value });
  const noise = h(
    "select", {},
    h("option", { value: "" }, "default (kinect)"),
    ["none", "gaussian", "kinect"].map((v) => h("option", { value: v }, v)),
  );
  const status = h("p", { class: "form-status", id: "submit-status", role: "status" });
  const form = h(
    "form",
    { id: "submit-form", class: "card", novalidate: true },
    h("h2", {}, "New job"),
    h(
      "div",
      { class: "fields" },
      field("n", "samples (n)", text("100", "20")),
      field("shard_size", "shard size", text("100", "10")),
      field("seed", "seed", text("0", "0")),
      field("resolution", "resolution", h("input", { type: "text", placeholder: "640x480",
        value: "320x240" }), "W×H"),
      field("noise", "noise", noise),
      field("parts", "parts", h("input", { type: "text", placeholder: "3-6" }), "min-max, 2-6"),
    ),
    h("div", { class: "actions" }, h("button", { type: "submit" }, "Submit job"), status),
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const el of form.querySelectorAll(".field-error")) el.textContent = "";
    for (const el of form.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
    status.textContent = "";
    status.className = "form-status";
    const value = (name) => form.elements[name].value.trim();
    const top = ["n", "shard_size", "seed"].filter((k) => value(k) !== "")
      .map((k) => `${JSON.stringify(k)}: ${jsonValue(value(k))}`);
    const config = {};
    for (const k of ["resolution", "noise", "parts"]) if (value(k) !== "") config[k] = value(k);
    const body = `{${[...top, `"config": ${JSON.stringify(config)}`].join(", ")}}`;
    try {
      const created = await (await request("/v1/jobs", { method: "POST", body })).json();
      status.textContent = `Job ${created.id} ${created.state}.`;
      onSubmitted(created.id);
    } catch (err) {
      if (onError(err)) return;
      const name = Object.keys(FIELDS).find((k) => FIELDS[k] === err.field);
      if (err instanceof ApiError && name) {
        document.getElementById(`e-${name}`).textContent = err.message;
        form.elements[name].setAttribute("aria-invalid", "true");
        form.elements[name].focus();
      } else {
        status.textContent = err.message;
        status.className = "form-status error";
      }
    }
  });
  return form;
}

/** Ask, then cancel; shared with the job's page. Returns whether it was cancelled. */
export async function cancelJob(id, onError) {
  if (!confirm(`Cancel job ${id}? Shards it has finished stay listed.`)) return false;
  try {
    await request(`/v1/jobs/${id}/cancel`, { method: "POST" });
    return true;
  } catch (err) {
    if (!onError(err)) alert(`Could not cancel ${id}: ${err.message}`);
    return false;
  }
}

function row(job, rate, refresh, onError) {
  const cancel = isTerminal(job.state) ? null : h("button", {
    class: "small danger", type: "button", disabled: job.cancel_requested,
    onclick: async () => { if (await cancelJob(job.id, onError)) refresh(); },
  }, job.cancel_requested ? "cancelling…" : "Cancel");
  const error = job.error
    ? h("details", { class: "job-error" }, h("summary", {}, job.error.trim().split("\n").at(-1)),
      h("pre", {}, job.error))
    : null;
  return h(
    "tr",
    { id: `job-${job.id}`, dataset: { id: job.id, state: job.state } },
    h("td", {}, h("a", { href: `/jobs/${job.id}`, class: "mono" }, job.id)),
    h("td", {}, stateBadge(job.state)),
    h("td", { class: "wide" }, progress(job, rate)),
    h("td", {}, time(job.created)),
    h("td", {}, time(job.finished)),
    h("td", { class: "error-cell" }, error),
    h("td", {}, cancel),
  );
}

export function jobsView(main, onError) {
  const rates = new Rates();
  const tbody = h("tbody");
  const updated = h("span", { class: "muted", id: "updated" });
  const count = h("span", { id: "job-count" });
  let timer = null;
  let stopped = false;
  let pending = null;

  async function refresh() {
    if (stopped) return;
    clearTimeout(timer);
    try {
      const jobs = await getJSON("/v1/jobs");
      if (stopped) return;
      if (!main.contains(tbody)) main.replaceChildren(form, section); // only once let in
      const now = Date.now();
      const open = new Set([...tbody.querySelectorAll("details[open]")]
        .map((d) => d.closest("tr").dataset.id));
      const rows = jobs.slice().reverse().map((j) => {
        const tr = row(j, rates.rate(j, now), refresh, onError);
        if (open.has(j.id)) tr.querySelector("details")?.setAttribute("open", "");
        if (j.id === pending) tr.classList.add("new");
        return tr;
      });
      tbody.replaceChildren(...rows);
      if (!jobs.length) {
        tbody.append(h("tr", {}, h("td", { colspan: "7", class: "muted" }, "No jobs yet.")));
      }
      count.textContent = `${jobs.length} job${jobs.length === 1 ? "" : "s"}`;
      updated.textContent = ` · updated ${new Date().toLocaleTimeString()}`;
    } catch (err) {
      if (onError(err)) return;
      updated.textContent = ` · ${err.message} (retrying)`;
    }
    if (!stopped) timer = setTimeout(refresh, POLL_MS);
  }

  const form = submitForm((id) => { pending = id; refresh(); }, onError);
  const section = h(
      "section",
      { class: "card" },
      h("h2", {}, "Jobs ", h("small", {}, count, updated)),
      h("div", { class: "scroll" }, h(
        "table",
        { id: "jobs" },
        h("thead", {}, h("tr", {}, ["id", "state", "progress", "created", "finished", "error", ""]
          .map((t) => h("th", {}, t)))),
        tbody,
      )),
    );
  refresh();
  return { stop() { stopped = true; clearTimeout(timer); } };
}
