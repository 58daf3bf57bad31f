// faultgrid dashboard: vanilla JS, no dependencies, served by the orchestrator (works offline).
//
// Pages (history URLs, all served the same index.html):
//   /dashboard/             sweeps with live progress, rate, ETA, infrastructure errors
//   /dashboard/sweeps/ID    heatmaps, the study's tables, episodes of a clicked cell, figures,
//                           sensitivity; #cell=<episode filter> selects a cell (shareable)
//   /dashboard/workers      who is connected, what each runs, episodes/s
//   /dashboard/episodes/CELL/N   a recorded episode: its video and its step trace, drawn
// Every page re-reads the API every POLL_MS (`?poll=MS` overrides) and re-renders in place.
// Everything shown comes from the JSON API (/api/...); nothing is computed server-side for the
// page alone except the figures, which are the same SVGs `faultgrid results plot` writes.
"use strict";

const POLL_MS = Number(new URLSearchParams(location.search).get("poll")) || 2000;
const AXES = "fault,level,release_at,joint,backbone,calibrator";
const FIGURES = ["heatmap", "friction-curve", "accumulation", "sensitivity"];
const FAULT_ORDER = { none: 0, range: 1, "range-stiff": 2, lock: 3, friction: 4 };
const CALIBRATOR_ORDER = { none: 0, cik: 1, jparc: 2 };

// ---------------------------------------------------------------- helpers

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (k === "style") e.style.cssText = v;
    else e.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return e;
}

async function api(path) {
  const r = await fetch(path, { cache: "no-store" });
  if (!r.ok) {
    let message = `${r.status} ${r.statusText}`;
    try { message = (await r.json()).error.message; } catch (_) { /* not JSON */ }
    const e = new Error(`${path}: ${message}`);
    e.status = r.status;
    throw e;
  }
  return r.json();
}

const pct = (r) => (r === null || r === undefined ? "–" : (100 * r).toFixed(1));
const num = (v, d) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));

function duration(s) {
  if (s === null || s === undefined) return "–";
  s = Math.round(s);
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${s % 60} s`;
  return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
}

function ago(ms) {
  return duration(Math.max(0, (Date.now() - ms) / 1000)) + " ago";
}

// Red (0) → yellow (0.5) → green (1), as in the figures.
function rateColour(r) {
  if (r === null || r === undefined) return "#fafbfc";
  const stops = [[215, 48, 39], [254, 224, 139], [26, 152, 80]];
  const t = Math.min(1, Math.max(0, r)) * 2;
  const [a, b] = t <= 1 ? [stops[0], stops[1]] : [stops[1], stops[2]];
  const f = t <= 1 ? t : t - 1;
  const c = a.map((x, i) => Math.round(x + (b[i] - x) * f));
  return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
}

function progressBar(recorded, total) {
  const frac = total > 0 ? recorded / total : 0;
  return el("span", { class: "progress", title: `${recorded} of ${total} episodes recorded` },
    el("span", { class: "done", style: `width:${(100 * frac).toFixed(1)}%` }),
    el("span", { class: "label" }, `${recorded} / ${total} (${(100 * frac).toFixed(0)}%)`));
}

function stateBadge(state) {
  return el("span", { class: `state state-${state}` }, state);
}

function wilsonTitle(row) {
  if (!row || row.n === 0) return "no episodes recorded";
  const d = row.versus_fault_free;
  const paired = d ? `; vs fault-free on ${d.pairs} paired episodes ${signed(d.delta)} points ` +
    `[${signed(d.ci95_low)}, ${signed(d.ci95_high)}], McNemar p ${d.p_value < 0.001 ? "< 0.001" : `= ${num(d.p_value, 3)}`}` : "";
  const pooled = row.pooled_rate !== undefined ? ` (mean of its cells' rates; pooled ${pct(row.pooled_rate)}%)` : "";
  return `n=${row.n}, successes=${row.successes}, rate ${pct(row.rate)}%${pooled}, ` +
    `Wilson 95% [${pct(row.ci95_low)}, ${pct(row.ci95_high)}]%, infra errors ${row.infra_errors}${paired}`;
}

function signed(x) {
  const v = Math.round(x * 1000) / 10;
  return `${v > 0 ? "+" : v < 0 ? "−" : "±"}${Math.abs(v).toFixed(1)}`;
}

// Adaptive stopping: the rule, open and stopped cells by reason, and every stopped cell.
function stoppingPanel(sweep, cells) {
  const st = sweep.stopping;
  if (!st) return [];
  const r = st.rule;
  const rule = [`max ${r.max}`, r.min ? `min ${r.min}` : null, r.ci_halfwidth ? `ci_halfwidth ${r.ci_halfwidth}` : null,
    r.versus_fault_free ? `versus_fault_free ${r.versus_fault_free}` : null, `alpha ${r.alpha || 0.05}`].filter(Boolean).join(", ");
  const stopped = cells.cells.filter((c) => c.stop);
  const interval = (p) => `[${pct(p[0])}, ${pct(p[1])}]%`;
  return [
    el("h2", {}, "Adaptive stopping"),
    el("p", { id: "stopping", "data-open": String(st.open), "data-saved": String(st.episodes_saved) },
      `Rule: ${rule}. ${st.open} cells open; stopped: ${st.stopped.map((s) => `${s.cells} ${s.reason}`).join(", ") || "none"}; ` +
      `${st.episodes_saved} episodes saved.`),
    stopped.length === 0 ? el("p", { class: "muted" }, "No cell has stopped yet.") : el("table", { id: "stopped-cells" },
      el("thead", {}, el("tr", {}, ["Task", "Fault", "Backbone", "Calibrator", "Stopped", "At n", "Successes", "Sequence", "vs fault-free"]
        .map((h) => el("th", {}, h)))),
      el("tbody", {}, stopped.map((c) => el("tr", { "data-cell": c.cell, "data-reason": c.stop.reason, "data-n": String(c.stop.n) },
        el("td", { class: "text" }, c.task), el("td", { class: "text" }, c.fault), el("td", { class: "text" }, c.backbone),
        el("td", { class: "text" }, c.calibrator), el("td", { class: "text" }, c.stop.reason), el("td", {}, String(c.stop.n)),
        el("td", {}, String(c.stop.successes)), el("td", {}, interval(c.stop.interval)),
        el("td", {}, c.stop.versus_fault_free ? `[${signed(c.stop.versus_fault_free[0])}, ${signed(c.stop.versus_fault_free[1])}]` : "–"))))),
  ];
}

// ---------------------------------------------------------------- results model

// A fault condition: the fault kind, its level and its release step.
const condKey = (c) => `${c.fault}|${c.level}|${c.release_at}`;
const cellKey = (b, c, cond, j) => `${b}|${c}|${condKey(cond)}|${j}`;

function condLabel(c) {
  let s = c.fault === "none" ? "fault-free" : c.fault;
  if (c.level !== null) s += ` ${c.level}`;
  if (c.release_at !== null) s += ` @0..${c.release_at}`;
  return s;
}

function condCompare(a, b) {
  const d = (FAULT_ORDER[a.fault] ?? 9) - (FAULT_ORDER[b.fault] ?? 9);
  if (d) return d;
  if ((a.release_at === null) !== (b.release_at === null)) return a.release_at === null ? -1 : 1;
  if (a.release_at !== b.release_at) return a.release_at - b.release_at;
  // The study lists range ratios from mild (0.05) to severe (0.03) and friction scales upwards.
  if (a.level !== b.level) return a.fault.startsWith("range") ? b.level - a.level : a.level - b.level;
  return 0;
}

function calibratorCompare(a, b) {
  const d = (CALIBRATOR_ORDER[a] ?? 9) - (CALIBRATOR_ORDER[b] ?? 9);
  return d || a.localeCompare(b);
}

// Everything the sweep page draws, from one results table.
function model(table) {
  const cells = new Map();
  const conds = new Map();
  const joints = new Set();
  const policies = new Map(); // backbone -> Set(calibrator)
  for (const row of table.rows) {
    const g = row.group;
    const cond = { fault: g.fault, level: g.level, release_at: g.release_at };
    cells.set(cellKey(g.backbone, g.calibrator, cond, g.joint), row);
    if (g.fault !== "none") conds.set(condKey(cond), cond);
    if (g.joint !== null) joints.add(g.joint);
    if (!policies.has(g.backbone)) policies.set(g.backbone, new Set());
    policies.get(g.backbone).add(g.calibrator);
  }
  const backbones = [...policies.keys()].sort();
  return {
    cells,
    conds: [...conds.values()].sort(condCompare),
    joints: [...joints].sort((a, b) => a - b),
    policies: backbones.map((b) => ({ backbone: b, calibrators: [...policies.get(b)].sort(calibratorCompare) })),
    get(b, c, cond, j) { return cells.get(cellKey(b, c, cond, j)); },
  };
}

const FAULT_FREE = { fault: "none", level: null, release_at: null };

// The episode filter of a cell (what a click lists).
function filterOf(backbone, calibrator, cond, joint) {
  const f = { backbone, calibrator, fault: cond.fault };
  if (cond.fault !== "none") {
    f.joint = joint;
    f.level = cond.level === null ? "none" : cond.level;
    f.release_at = cond.release_at === null ? "none" : cond.release_at;
  }
  return f;
}

function cellTd(sweep, row, backbone, calibrator, cond, joint, attrs) {
  const filter = new URLSearchParams(filterOf(backbone, calibrator, cond, joint)).toString();
  const rate = row ? row.rate : null;
  const td = el("td", {
    class: `cell${attrs && attrs.class ? " " + attrs.class : ""}`,
    title: wilsonTitle(row),
    style: attrs && attrs.coloured ? `background:${rateColour(rate)}` : null,
    "data-backbone": backbone, "data-calibrator": calibrator, "data-fault": cond.fault,
    "data-level": cond.level ?? "", "data-release-at": cond.release_at ?? "",
    "data-joint": joint ?? "", "data-rate": rate ?? "", "data-n": row ? row.n : 0,
    "data-filter": filter, rowspan: attrs && attrs.rowspan,
    onclick: () => { location.hash = "cell=" + encodeURIComponent(filter); },
  }, row ? pct(rate) : "–");
  if (current.filter === filter) td.classList.add("selected");
  return td;
}

// ---------------------------------------------------------------- pages

const current = { page: null, sweep: null, filter: null, figuresAt: null };

async function sweepsPage(main) {
  const list = await api("/api/sweeps");
  const rows = list.sweeps.map((s) => {
    const p = s.progress;
    return el("tr", { "data-sweep-id": s.id },
      el("td", {}, el("a", { href: `/dashboard/sweeps/${s.id}` }, String(s.id))),
      el("td", { class: "text name" }, el("a", { href: `/dashboard/sweeps/${s.id}` }, s.name)),
      el("td", { class: "text" }, stateBadge(s.state)),
      el("td", { class: "text" }, progressBar(p.recorded, p.episodes_total)),
      el("td", { class: "recorded" }, String(p.recorded)),
      el("td", { class: "total" }, String(p.episodes_total)),
      el("td", { class: "success", title: `${p.successes} successes, ${p.task_failures} task failures` },
        p.recorded ? pct(p.successes / p.recorded) : "–"),
      el("td", { class: "rate" }, num(s.episodes_per_s, 2)),
      el("td", { class: "eta" }, duration(s.eta_s)),
      el("td", { class: "infra" }, String(p.infra_errors)),
      el("td", { class: "failed" }, String(p.jobs_failed)),
      el("td", { class: "text muted" }, new Date(s.created_at_ms).toLocaleString()));
  });
  main.replaceChildren(
    el("h1", {}, "Sweeps"),
    list.sweeps.length === 0
      ? el("p", { class: "muted" }, "No sweeps yet: launch one with `faultgrid sweep launch SPEC.toml`.")
      : el("table", { id: "sweeps" },
        el("thead", {}, el("tr", {},
          ["ID", "Name", "State", "Progress", "Recorded", "Total", "Success %", "Episodes/s", "ETA",
            "Infra errors", "Failed jobs", "Launched"].map((h) => el("th", {}, h)))),
        el("tbody", {}, rows)));
}

function heatmaps(sweep, m) {
  const out = [];
  for (const { backbone, calibrators } of m.policies) {
    for (const calibrator of calibrators) {
      const head = el("tr", {}, el("th", { class: "text" }, "joint"),
        el("th", {}, "fault-free"), m.conds.map((c) => el("th", {}, condLabel(c))));
      const body = [];
      const joints = m.joints.length ? m.joints : [null];
      joints.forEach((j, i) => {
        const tr = el("tr", { "data-joint": j ?? "" }, el("th", { class: "text" }, j === null ? "–" : `j${j}`));
        if (i === 0) {
          const ff = m.get(backbone, calibrator, FAULT_FREE, null);
          tr.append(cellTd(sweep, ff, backbone, calibrator, FAULT_FREE, null, { coloured: true, rowspan: joints.length }));
        }
        for (const c of m.conds) {
          const row = j === null ? undefined : m.get(backbone, calibrator, c, j);
          tr.append(row ? cellTd(sweep, row, backbone, calibrator, c, j, { coloured: true })
            : el("td", { class: "empty", title: "not in this sweep" }, "·"));
        }
        body.push(tr);
      });
      out.push(el("div", { class: "panel" },
        el("h3", {}, `${backbone} · ${calibrator === "none" ? "base" : calibrator}`),
        el("table", { class: "heatmap", "data-backbone": backbone, "data-calibrator": calibrator },
          el("thead", {}, head), el("tbody", {}, body))));
    }
  }
  return out;
}

// The study's table: a fault-free row, then per level one row per joint and their average;
// base and calibrators side by side per backbone, the best of each backbone's row in bold.
function studyTable(sweep, m, title, conds, levelLabel) {
  const cols = m.policies.flatMap((p) => p.calibrators.map((c) => ({ backbone: p.backbone, calibrator: c })));
  const head1 = el("tr", {}, el("th", { class: "text", rowspan: 2 }, "Level"), el("th", { class: "text", rowspan: 2 }, "J."),
    m.policies.map((p) => el("th", { colspan: p.calibrators.length }, p.backbone)));
  const head2 = el("tr", {}, cols.map((c) => el("th", {}, c.calibrator === "none" ? "Base" : c.calibrator)));
  const rows = [];
  const emit = (cls, label, joint, values, make) => {
    // values[i]: the rate shown in column i (or null); make(i) builds the cell.
    const tds = cols.map((_, i) => make(i));
    for (const p of m.policies) {
      const idx = cols.map((c, i) => (c.backbone === p.backbone ? i : -1)).filter((i) => i >= 0);
      const vals = idx.map((i) => values[i]).filter((v) => v !== null && v !== undefined);
      if (idx.length < 2 || vals.length === 0) continue;
      const best = Math.max(...vals);
      for (const i of idx) if (values[i] === best) tds[i].classList.add("best");
    }
    rows.push(el("tr", { class: cls }, el("td", { class: "text" }, label), el("td", { class: "text" }, joint), tds));
  };
  const ff = cols.map((c) => m.get(c.backbone, c.calibrator, FAULT_FREE, null));
  emit("fault-free", "fault-free", "–", ff.map((r) => (r ? r.rate : null)),
    (i) => cellTd(sweep, ff[i], cols[i].backbone, cols[i].calibrator, FAULT_FREE, null));
  for (const cond of conds) {
    const perJoint = m.joints.map((j) => cols.map((c) => m.get(c.backbone, c.calibrator, cond, j)));
    m.joints.forEach((j, k) => {
      const cells = perJoint[k];
      if (cells.every((r) => !r)) return;
      emit("joint", levelLabel(cond), `j${j}`, cells.map((r) => (r ? r.rate : null)), (i) => cells[i]
        ? cellTd(sweep, cells[i], cols[i].backbone, cols[i].calibrator, cond, j)
        : el("td", { class: "empty" }, "·"));
    });
    // Avg.: the mean of the per-joint rates (as the study averages joints), not pooled episodes.
    const avg = cols.map((_, i) => {
      const rates = perJoint.map((cells) => cells[i]).filter((r) => r && r.n > 0).map((r) => r.rate);
      return rates.length ? rates.reduce((a, b) => a + b, 0) / rates.length : null;
    });
    emit("avg", levelLabel(cond), "Avg.", avg, (i) => el("td", {
      class: "avg", title: "mean of the per-joint success rates",
      "data-backbone": cols[i].backbone, "data-calibrator": cols[i].calibrator, "data-condition": condKey(cond),
      "data-rate": avg[i] ?? "",
    }, pct(avg[i])));
  }
  return el("div", { class: "panel" }, el("h3", {}, title),
    el("table", { class: "study", "data-panel": title }, el("thead", {}, head1, head2), el("tbody", {}, rows)));
}

function studyTables(sweep, m) {
  const panels = [];
  const limit = m.conds.filter((c) => c.release_at === null && (c.fault.startsWith("range") || c.fault === "lock"));
  const friction = m.conds.filter((c) => c.release_at === null && c.fault === "friction");
  const released = m.conds.filter((c) => c.release_at !== null);
  if (limit.length) panels.push(studyTable(sweep, m, "Joint limit", limit, (c) => (c.fault === "lock" ? "Locked" : c.fault === "range-stiff" ? `${c.level} (stiff)` : String(c.level))));
  if (friction.length) panels.push(studyTable(sweep, m, "Friction", friction, (c) => String(c.level)));
  if (released.length) panels.push(studyTable(sweep, m, "Fault accumulation (released at step)", released,
    (c) => `${c.fault}${c.level === null ? "" : " " + c.level} @0..${c.release_at}`));
  if (!panels.length) panels.push(studyTable(sweep, m, "Fault-free", [], () => ""));
  return panels;
}

async function episodesPanel(sweep) {
  const box = el("div", { id: "episodes" });
  if (!current.filter) {
    box.append(el("p", { class: "muted" }, "Click a cell to list its episodes."));
    return box;
  }
  const params = new URLSearchParams(current.filter);
  const page = await api(`/api/sweeps/${sweep.id}/episodes?${params}&limit=200`);
  const shown = [...params].map(([k, v]) => `${k}=${v}`).join(", ");
  box.append(el("p", {}, `Episodes with ${shown}: `, el("b", { class: "count" }, String(page.episodes.length)),
    page.next_after ? " (first 200)" : "", " ", el("a", { href: "#", onclick: (e) => { e.preventDefault(); location.hash = ""; } }, "clear")));
  box.append(el("table", { class: "episodes" },
    el("thead", {}, el("tr", {}, ["Record", "Task", "Fault", "Episode", "Outcome", "Steps", "Wall s", "Worker", "Recording"].map((h) => el("th", {}, h)))),
    el("tbody", {}, page.episodes.map((e) => el("tr", { "data-episode": e.episode, "data-cell": e.cell_id },
      el("td", {}, String(e.id)), el("td", { class: "text" }, e.task), el("td", { class: "text" }, e.fault),
      el("td", { class: "episode" }, String(e.episode)),
      el("td", { class: `text outcome outcome-${e.outcome.kind}`, title: e.outcome.reason || "" }, e.outcome.kind),
      el("td", {}, String(e.steps)), el("td", {}, num(e.wall_time_s, 2)), el("td", { class: "text" }, e.worker),
      el("td", { class: "text recording" }, (e.media || []).length
        ? el("a", { class: "watch", href: `/dashboard/episodes/${e.cell_id}/${e.episode}` }, "▶ watch")
        : el("span", { class: "muted" }, "–")))))));
  return box;
}

function figuresPanel(sweep, old) {
  // Keep the images while the recorded count is unchanged (no flicker every poll).
  if (old && current.figuresAt === sweep.progress.recorded) return old;
  current.figuresAt = sweep.progress.recorded;
  return el("div", { class: "figures", id: "figures" }, FIGURES.map((kind) => {
    const url = `/api/sweeps/${sweep.id}/figures/${kind}`;
    const note = el("div", { class: "muted note" });
    const img = el("img", { src: `${url}?v=${sweep.progress.recorded}`, alt: `${kind} figure`, "data-kind": kind });
    img.addEventListener("error", async () => {
      img.remove();
      try { await api(url); } catch (e) { note.textContent = e.message; }
    });
    return el("div", { class: "figure" }, img, note,
      el("div", { class: "links" }, `${kind}: `, el("a", { href: url }, "SVG"), " · ", el("a", { href: `${url}?format=png` }, "PNG")));
  }));
}

function sensitivityPanel(report) {
  const groups = report.groups.filter((g) => g.episodes > 0);
  if (!groups.length) return el("p", { class: "muted", id: "sensitivity" }, "Needs successful fault-free episodes.");
  return el("div", { class: "panels", id: "sensitivity" }, groups.map((g) => el("div", { class: "panel" },
    el("h3", {}, `${g.backbone} · ${g.calibrator === "none" ? "base" : g.calibrator} (${g.episodes} fault-free successes)`),
    el("table", { class: "sensitivity", "data-backbone": g.backbone, "data-calibrator": g.calibrator },
      el("thead", {}, el("tr", {}, ["J.", "usage ū", "κ̄ (m/rad)", "S = ū κ̄", "S normalised", "lock success %"].map((h) => el("th", {}, h)))),
      el("tbody", {}, g.joints.map((j) => el("tr", { "data-joint": j.joint },
        el("td", { class: "text" }, `j${j.joint}`), el("td", {}, num(j.usage, 3)), el("td", {}, num(j.kappa, 3)),
        el("td", {}, num(j.sensitivity, 4)), el("td", { class: "normalised" }, num(j.normalised, 3)),
        el("td", { class: "lock", title: wilsonTitle(j.lock) }, j.lock ? pct(j.lock.rate) : "–"))))))));
}

async function sweepPage(main, id) {
  const [sweep, table, sens] = await Promise.all([
    api(`/api/sweeps/${id}`),
    api(`/api/sweeps/${id}/results?group_by=${AXES}&paired=true`),
    api(`/api/sweeps/${id}/sensitivity`),
  ]);
  const cells = sweep.stopping ? await api(`/api/sweeps/${id}/cells`) : null;
  // Under a stopping rule cells stop at different counts: a group's colour is the mean of its
  // cells' rates (each cell once, as the study's tables average), not the pooled rate.
  const m = model(sweep.stopping ? { ...table, rows: table.rows.map((r) =>
    ({ ...r, rate: r.cell_mean_rate ?? r.rate, pooled_rate: r.rate })) } : table);
  const p = sweep.progress;
  const card = (label, value, cls) => el("div", { class: `card ${cls}` }, el("b", {}, value), label);
  const episodes = await episodesPanel(sweep);
  const oldFigures = main.querySelector("#figures");
  const paused = (sweep.paused_backbones || []).map((b) =>
    el("p", { class: "paused" }, `Backbone ${b.backbone} paused after ${b.consecutive_failures} infrastructure errors: ${b.last_reason}. Fix it, then \`faultgrid sweep resume ${sweep.id}\`.`));
  main.replaceChildren(
    el("h1", {}, `Sweep ${sweep.id}: ${sweep.name} `, stateBadge(sweep.state)),
    el("div", { class: "cards", id: "summary" },
      el("div", { class: "card" }, progressBar(p.recorded, p.episodes_total), el("br"), "progress"),
      card("recorded", String(p.recorded), "recorded"), card("total", String(p.episodes_total), "total"),
      card("successes", String(p.successes), "successes"), card("episodes/s", num(sweep.episodes_per_s, 2), "rate"),
      card("ETA", duration(sweep.eta_s), "eta"), card("infra errors", String(p.infra_errors), "infra"),
      card("cells", String(sweep.cells), "cells")),
    ...paused,
    ...stoppingPanel(sweep, cells),
    el("h2", {}, "Success rate: joint × fault level"),
    el("p", { class: "legend" }, "0% ", el("span", { class: "swatch" }), " 100% · hover a cell for n, its Wilson 95% interval and its paired difference to fault-free, click it for its episodes"),
    el("div", { class: "panels", id: "heatmaps" }, heatmaps(sweep, m)),
    el("h2", {}, "The study's tables (success %)"),
    el("div", { class: "panels", id: "study" }, studyTables(sweep, m)),
    el("h2", {}, "Episodes"),
    episodes,
    el("h2", {}, "Usage-weighted end-effector sensitivity"),
    sensitivityPanel(sens),
    el("h2", {}, "Figures"),
    figuresPanel(sweep, oldFigures));
}

// ---------------------------------------------------------------- one recorded episode

function svg(tag, attrs, ...children) {
  const e = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs || {})) if (v !== undefined && v !== null) e.setAttribute(k, String(v));
  for (const c of children.flat()) if (c) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

// A line chart of equally long series [{ name, values, colour, dash }] against the control step
// (or, with `xy`, of [x, y] pairs): every polyline carries its series name and point count.
function lineChart(id, title, series, { xy = false, unit = "" } = {}) {
  const W = 460, H = 220, L = 54, R = 10, T = 24, B = 28;
  const shown = series.filter((s) => s.values && s.values.length);
  const pts = shown.flatMap((s) => s.values.map((v, i) => (xy ? v : [i, v])));
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  let [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  if (!(x1 > x0)) x1 = x0 + 1;
  if (!(y1 > y0)) { y0 -= 0.5; y1 += 0.5; }
  const px = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const py = (y) => H - B - ((y - y0) / (y1 - y0)) * (H - T - B);
  const fmt = (v) => (Math.abs(v) >= 100 ? v.toFixed(0) : Math.abs(v) >= 1 ? v.toFixed(2) : v.toFixed(3));
  return el("figure", { class: "chart", id },
    svg("svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}` },
      svg("text", { x: L, y: 14, class: "title" }, title),
      svg("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, class: "axis" }),
      svg("line", { x1: L, y1: T, x2: L, y2: H - B, class: "axis" }),
      svg("text", { x: L - 4, y: T + 4, class: "tick", "text-anchor": "end" }, fmt(y1) + unit),
      svg("text", { x: L - 4, y: H - B, class: "tick", "text-anchor": "end" }, fmt(y0) + unit),
      svg("text", { x: W - R, y: H - 8, class: "tick", "text-anchor": "end" }, xy ? `x ${fmt(x0)}..${fmt(x1)} m` : `step ${x1}`),
      shown.map((s) => svg("polyline", {
        class: "series", "data-series": s.name, "data-points": s.values.length, stroke: s.colour, fill: "none",
        "stroke-width": 1.6, "stroke-dasharray": s.dash || null,
        points: s.values.map((v, i) => (xy ? v : [i, v])).map(([x, y]) => `${px(x).toFixed(1)},${py(y).toFixed(1)}`).join(" "),
      }))),
    el("figcaption", {}, shown.map((s) => el("span", { class: "key" },
      el("span", { class: "swatch-line", style: `border-color:${s.colour};border-top-style:${s.dash ? "dashed" : "solid"}` }), s.name))));
}

function traceCharts(trace) {
  const joint = /j(\d)/.exec(trace.fault);
  const col = (rows, j) => rows.map((r) => r[j]);
  const charts = [];
  if (joint) {
    const j = Number(joint[1]);
    charts.push(
      lineChart("chart-q", `j${j} position (rad): realised vs commanded`, [
        { name: "realised", values: col(trace.q, j), colour: "#c0392b" },
        { name: "commanded", values: col(trace.q_commanded, j), colour: "#2f6fdf", dash: "5 3" }]),
      lineChart("chart-qd", `j${j} velocity (rad/s): realised vs commanded`, [
        { name: "realised", values: col(trace.qd, j), colour: "#c0392b" },
        { name: "commanded", values: col(trace.qd_commanded, j), colour: "#2f6fdf", dash: "5 3" }]),
      lineChart("chart-torque", `j${j} torque (N·m): controller vs constraint`, [
        { name: "controller", values: col(trace.torque, j), colour: "#6c3483" },
        { name: "constraint", values: col(trace.constraint_torque, j), colour: "#d68910" }]));
  }
  const xy = (rows) => (rows || []).map((p) => [p[0], p[1]]);
  charts.push(lineChart("chart-path", "grip site, top view (y against x, m)", [
    { name: "this episode", values: xy(trace.eef), colour: "#c0392b" },
    { name: "same commands, healthy", values: xy(trace.eef_commanded), colour: "#2f6fdf", dash: "5 3" },
    { name: "fault-free twin", values: xy(trace.twin_eef), colour: "#1e8449" }], { xy: true }));
  const residual = trace.action.map((a, i) => Math.hypot(a[0] - trace.base_action[i][0], a[1] - trace.base_action[i][1], a[2] - trace.base_action[i][2]));
  charts.push(lineChart("chart-residual", `calibrator residual |Δa_xyz| (${trace.calibrator})`, [
    { name: "residual", values: residual, colour: "#117a65" }]));
  return charts;
}

async function episodePage(main, cell, episode) {
  const key = `${cell}/${episode}`;
  if (main.dataset.viewing === key) return; // rendered: keep the video playing across polls
  const media = await api(`/api/cells/${cell}/episodes/${episode}/media`);
  const video = media.find((m) => m.kind === "video");
  const traceRef = media.find((m) => m.kind === "trace");
  const trace = traceRef ? await api(`/api/media/${traceRef.sha256}`) : null;
  const outcome = trace ? trace.outcome.kind : "";
  main.replaceChildren(
    el("h1", {}, `Episode ${episode} of cell ${cell.slice(0, 12)}…`),
    trace && el("p", { id: "episode-meta", "data-steps": trace.action.length, "data-outcome": outcome },
      `${trace.task} · init ${trace.init} · fault ${trace.fault} · ${trace.backbone} + ${trace.calibrator} · `,
      el("b", { class: `outcome-${outcome}` }, outcome), ` after ${trace.action.length} steps`,
      trace.twin_outcome ? ` · fault-free twin: ${trace.twin_outcome.kind}` : ""),
    video && Object.assign(el("video", { id: "episode-video", controls: true, playsinline: true, preload: "auto",
      src: `/api/media/${video.sha256}`, width: 768, "data-frames": video.frames, "data-stride": video.stride }),
    { muted: true }), // a script-made element is muted by its property (so it may play unasked), not the attribute
    video && el("p", { class: "legend" }, `agentview (left) and wrist camera, a frame every ${video.stride} control steps (${video.frames} frames), as the policy saw them`),
    el("h2", {}, "Step trace"),
    trace ? el("div", { class: "charts", id: "trace" }, traceCharts(trace)) : el("p", { class: "muted" }, "No trace recorded."));
  main.dataset.viewing = key;
}

async function workersPage(main) {
  const list = await api("/api/workers");
  main.replaceChildren(
    el("h1", {}, "Workers"),
    list.workers.length === 0
      ? el("p", { class: "muted" }, "No worker has connected yet: start one with `faultgrid worker --connect tcp/HOST:7447`.")
      : el("table", { id: "workers" },
        el("thead", {}, el("tr", {}, ["", "Worker", "Backbones", "Slots", "Running now", "Episodes/s", "Recorded",
          "Infra errors", "Last seen"].map((h) => el("th", {}, h)))),
        el("tbody", {}, list.workers.map((w) => el("tr", { "data-worker": w.worker, "data-connected": String(w.connected) },
          el("td", {}, el("span", { class: `dot${w.connected ? " on" : ""}`, title: w.connected ? "connected" : "not seen within a lease" })),
          el("td", { class: "text name" }, w.worker),
          el("td", { class: "text" }, w.backbones.length ? w.backbones.join(", ") : "any"),
          el("td", {}, w.env_slots ? String(w.env_slots) : "–"),
          el("td", { class: "text running" }, w.running.length === 0 ? el("span", { class: "muted" }, "idle")
            : el("ul", { class: "running" }, w.running.map((r) => el("li", { "data-lease": r.lease_id },
              `${r.task} ${r.fault} ${r.backbone}/${r.calibrator}: ${r.reported}/${r.episodes} episodes`)))),
          el("td", { class: "rate" }, num(w.episodes_per_s, 2)),
          el("td", { class: "recorded" }, String(w.episodes_recorded)),
          el("td", { class: "infra" }, String(w.infra_errors)),
          el("td", { class: "text muted" }, ago(w.last_seen_ms)))))));
}

// ---------------------------------------------------------------- routing and polling

function route() {
  const path = location.pathname.replace(/\/+$/, "");
  let m;
  if (path === "/dashboard" || path === "") return { name: "sweeps", render: sweepsPage };
  if (path === "/dashboard/workers") return { name: "workers", render: workersPage };
  if ((m = path.match(/^\/dashboard\/sweeps\/(\d+)$/))) return { name: "sweeps", render: (main) => sweepPage(main, Number(m[1])) };
  if ((m = path.match(/^\/dashboard\/episodes\/([0-9a-f]+)\/(\d+)$/))) return { name: "sweeps", render: (main) => episodePage(main, m[1], Number(m[2])) };
  return { name: null, render: async (main) => main.replaceChildren(el("h1", {}, "No such page"), el("p", {}, el("a", { href: "/dashboard/" }, "Sweeps"))) };
}

function readHash() {
  const h = location.hash.replace(/^#/, "");
  current.filter = h.startsWith("cell=") ? decodeURIComponent(h.slice(5)) : null;
}

let timer = null;
async function refresh() {
  clearTimeout(timer);
  const r = route();
  for (const a of document.querySelectorAll("[data-nav]")) a.classList.toggle("active", a.dataset.nav === r.name);
  const banner = document.getElementById("error");
  try {
    await r.render(document.getElementById("app"));
    banner.hidden = true;
    document.body.dataset.ready = "1";
    document.body.dataset.updates = String(Number(document.body.dataset.updates || 0) + 1);
    document.getElementById("live").textContent = `live · updated ${new Date().toLocaleTimeString()}`;
  } catch (e) {
    banner.hidden = false;
    banner.textContent = `Cannot read the orchestrator's API: ${e.message}. Retrying every ${POLL_MS / 1000} s.`;
    document.body.dataset.error = e.message;
  }
  timer = setTimeout(refresh, POLL_MS);
}

// The pure layout functions, for the browser test's synthetic cases and for debugging.
window.faultgrid = { model, heatmaps, studyTables, condLabel, filterOf, stoppingPanel, wilsonTitle };

window.addEventListener("hashchange", () => { readHash(); refresh(); });
readHash();
refresh();
