// tagorder dashboard: plain JavaScript over the JSON API, no external assets.
"use strict";

const $ = (sel) => document.querySelector(sel);
let current = null;

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c === null || c === undefined ? "" : c);
  return e;
}

async function api(path, options = {}) {
  const r = await fetch(path, options);
  if (!r.ok) {
    let detail = r.statusText;
    try { detail = (await r.json()).detail; } catch (e) { /* not JSON */ }
    throw new Error(`${r.status}: ${typeof detail === "string" ? detail : JSON.stringify(detail)}`);
  }
  return r.json();
}

function say(text) { $("#message").textContent = text; }

function name(epc, labels) { return epc === null ? "(shelf end)" : (labels[epc] || epc); }

async function loadShelves() {
  const shelves = await api("/api/shelves");
  const ul = $("#shelves");
  ul.replaceChildren();
  for (const s of shelves) {
    const li = el("li", { class: "shelf" + (current === s.id ? " selected" : ""),
                          "data-shelf": s.id, onclick: () => showShelf(s.id) },
                  s.name, el("span", { class: "count" },
                             `${s.n_items} items, ${s.open_alerts} open`));
    ul.append(li);
  }
  if (current === null && shelves.length) await showShelf(shelves[0].id);
}

async function act(id, what) {
  const token = $("#token").value.trim();
  localStorage.setItem("tagorder-token", token);
  try {
    await api(`/api/alerts/${id}/${what}`, { method: "POST",
      headers: { Authorization: `Bearer ${token}` } });
    say("");
  } catch (e) { say(`${what}: ${e.message}`); }
  await refresh();
}

async function loadAlerts() {
  const alerts = await api("/api/alerts?status=open");
  const ul = $("#alerts");
  ul.replaceChildren();
  if (!alerts.length) ul.append(el("li", { class: "hint" }, "none"));
  for (const a of alerts) {
    ul.append(el("li", { class: "alert", "data-alert": a.id },
      el("b", {}, a.label || a.epc), ` (${a.shelf}): found at place ${a.found.rank}, belongs at `
        + `position ${a.belongs.position}`,
      el("button", { class: "ack", onclick: () => act(a.id, "ack") }, "acknowledge"),
      el("button", { class: "resolve", onclick: () => act(a.id, "resolve") }, "resolve")));
  }
}

async function loadLive() {
  // live surveys still streaming their reads (tagorder survey --upload), and those that
  // stopped sending (abandoned: their reads are kept until an admin deletes them)
  const surveys = (await api("/api/surveys?limit=50")).filter(
    (s) => s.status === "receiving" || s.status === "abandoned");
  const ul = $("#live");
  ul.replaceChildren();
  if (!surveys.length) ul.append(el("li", { class: "hint" }, "none"));
  for (const s of surveys) {
    if (s.status === "abandoned") {
      ul.append(el("li", { class: "live abandoned", "data-survey": s.id, title: s.error || "" },
        el("b", {}, `survey ${s.id}`), ` ${s.filename}: `,
        el("span", { class: "badge abandoned" }, "abandoned"), ", no chunk since ",
        el("span", { class: "since" }, s.last_chunk_at || s.created_at), ", ",
        el("span", { class: "reads" }, `${s.reads_received} reads`), " kept"));
      continue;
    }
    ul.append(el("li", { class: "live", "data-survey": s.id },
      el("b", {}, `survey ${s.id}`), ` ${s.filename}: receiving, `,
      el("span", { class: "reads" }, `${s.reads_received} reads`), " so far"));
  }
}

async function showShelf(id) {
  current = id;
  const s = await api(`/api/shelves/${id}`);
  const labels = Object.fromEntries(s.catalogue.map((c) => [c.epc, c.label]));
  const sec = $("#shelf");
  sec.replaceChildren(el("h2", {}, `Shelf ${s.name}`));
  const measured = el("table", { id: "measured" },
    el("tr", {}, el("th", {}, "place"), el("th", {}, "measured"), el("th", {}, "x (m)"),
       el("th", {}, "confidence"), el("th", {}, "status")));
  const byEpc = {};
  if (s.measured) {
    for (const t of s.measured.order) {
      byEpc[t.epc] = t;
      const status = t.status === "misplaced"
        ? el("span", {}, el("span", { class: "badge misplaced" }, "misplaced"),
             ` belongs at ${t.belongs_position}, between ${name(t.belongs_between[0], labels)}`
             + ` and ${name(t.belongs_between[1], labels)}`)
        : el("span", { class: `badge ${t.status}` }, t.status);
      measured.append(el("tr", { class: t.status, "data-epc": t.epc },
        el("td", {}, t.place), el("td", {}, name(t.epc, labels)),
        el("td", {}, t.x_m === null ? "-" : t.x_m.toFixed(3)),
        el("td", {}, t.confidence === null ? "-" : t.confidence.toFixed(2)), el("td", {}, status)));
    }
  }
  const catalogue = el("table", { id: "catalogue" },
    el("tr", {}, el("th", {}, "position"), el("th", {}, "catalogue"), el("th", {}, "EPC")));
  for (const c of s.catalogue) {
    const moved = byEpc[c.epc] && byEpc[c.epc].status === "misplaced";
    catalogue.append(el("tr", { class: moved ? "misplaced" : "" },
      el("td", {}, c.position), el("td", {}, c.label || c.epc), el("td", {}, c.epc)));
  }
  sec.append(el("div", { class: "cols" },
    el("div", {}, el("h3", {}, s.measured ? `Measured (survey ${s.measured.survey_id}, `
        + `${s.measured.method})` : "Measured: no survey yet"), measured),
    el("div", {}, el("h3", {}, "Catalogue"), catalogue)));
  const hist = el("table", { id: "history" },
    el("tr", {}, el("th", {}, "survey"), el("th", {}, "when"), el("th", {}, "misplaced")));
  for (const h of s.history) {
    hist.append(el("tr", {}, el("td", {}, h.survey_id), el("td", {}, h.at),
                   el("td", {}, h.n_misplaced)));
  }
  sec.append(el("h3", {}, "Survey history"), hist);
  if (s.measured && s.measured.order.length) {
    const pick = s.measured.order.find((t) => t.status === "misplaced") || s.measured.order[0];
    const img = el("img", { class: "hologram", id: "hologram", alt: `hologram of ${pick.epc}`,
      src: `/api/surveys/${s.measured.survey_id}/hologram/${pick.epc}.png` });
    sec.append(el("h3", {}, `Hologram of ${name(pick.epc, labels)}`), img);
  }
  for (const li of document.querySelectorAll("#shelves li")) {
    li.classList.toggle("selected", Number(li.dataset.shelf) === id);
  }
}

async function refresh() {
  try {
    await loadShelves();
    await loadAlerts();
    await loadLive();
    if (current !== null) await showShelf(current);
  } catch (e) { say(e.message); }
}

$("#token").value = localStorage.getItem("tagorder-token") || "";
refresh();
setInterval(() => loadLive().catch((e) => say(e.message)), 2000);
