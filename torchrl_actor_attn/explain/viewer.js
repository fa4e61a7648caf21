// The explanation viewer's script (torchrl_actor_attn/explain/viewer.py inlines it into each page).
// Plain JavaScript, no library, no build step: it reads the episode from the page's JSON block and
// draws the world, the attention arrows and the timeline on canvases. window.viewer exposes the
// state and what was drawn, for the tests and for a curious reader's console.
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("episode-data").textContent);
  var T = D.n_steps, N = D.agents.length, L = D.landmarks.length;
  var SIZE = 560, TL_H = 180, TL_PAD = { left: 40, right: 12, top: 16, bottom: 24 };
  var sourceById = {};
  D.sources.forEach(function (s) { sourceById[s.id] = s; });
  var state = { step: 1, agents: [initialAgent()], source: "actor", playing: false, speed: 1 };
  var drawn = [];
  var timer = null;

  function initialAgent() {
    if (D.scene && typeof D.scene.target === "number") return D.scene.target;
    return 0;
  }

  // ------------------------------------------------------------------------------ DOM helpers
  function el(tag, attrs, children) {
    var e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) {
      if (k === "text") e.textContent = attrs[k];
      else if (k === "className") e.className = attrs[k];
      else e.setAttribute(k, attrs[k]);
    });
    (children || []).forEach(function (c) { e.appendChild(typeof c === "string" ? document.createTextNode(c) : c); });
    return e;
  }
  function actionText(a) {  // an index, or a continuous action vector
    return Array.isArray(a) ? "[" + a.map(fmt).join(", ") + "]" : String(a);
  }
  function fmt(v) { return v === null || v === undefined ? "–" : (Math.abs(v) >= 100 ? v.toFixed(1) : v.toFixed(3)); }
  function swatch(color) { var s = el("span", { className: "swatch" }); s.style.background = color; return s; }
  function agentName(i) { return D.agents[i].label; }
  function keyName(kind, j) { return kind === "agent" ? D.agents[j].label : D.landmarks[j].label; }
  function inArena(p) { return Math.max(Math.abs(p[0]), Math.abs(p[1])) <= D.arena_radius; }

  // ------------------------------------------------------------------------------ layout
  var worldCanvas = el("canvas", { id: "world" });
  var tlCanvas = el("canvas", { id: "timeline" });
  var tooltip = el("div", { id: "tooltip" });
  tooltip.hidden = true;
  var slider = el("input", { id: "step", type: "range", min: "1", max: String(T), value: "1", step: "1",
                             "aria-label": "step" });
  var playButton = el("button", { id: "play", type: "button", text: "Play" });
  var stepLabel = el("span", { id: "step-label" });
  var speedSelect = el("select", { id: "speed", "aria-label": "speed" });
  [["0.5", "0.5×"], ["1", "1×"], ["2", "2×"], ["4", "4×"]].forEach(function (o) {
    var opt = el("option", { value: o[0], text: o[1] });
    if (o[0] === "1") opt.selected = true;
    speedSelect.appendChild(opt);
  });
  var agentsBox = el("fieldset", { id: "agents-box" }, [el("legend", { text: "attention of" })]);
  var sourceBox = el("fieldset", { id: "source-box" }, [el("legend", { text: "source" })]);
  var keysBox = el("fieldset", { id: "keys-box" }, [el("legend", { id: "keys-legend", text: "keys" })]);
  var keysDiv = el("div", { id: "keys" });
  keysBox.appendChild(keysDiv);
  var factsBox = el("fieldset", { id: "facts" }, [el("legend", { text: "episode" })]);
  var left = el("div", { id: "left" }, [
    worldCanvas, tooltip,
    el("div", { id: "controls" }, [playButton, slider, stepLabel, el("label", {}, ["speed ", speedSelect])]),
    tlCanvas,
    el("div", { className: "note", id: "timeline-note" }),
  ]);
  var side = el("div", { id: "side" }, [agentsBox, sourceBox, keysBox, factsBox]);
  document.body.appendChild(el("h1", { id: "title", text: D.title }));
  document.body.appendChild(el("div", { id: "subtitle", text: D.meta.command ? D.meta.command : "" }));
  document.body.appendChild(el("div", { id: "layout" }, [left, side]));

  function setupCanvas(canvas, w, h) {
    var dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    canvas.style.width = w + "px";
    canvas.style.height = h + "px";
    var ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return ctx;
  }
  var wctx = setupCanvas(worldCanvas, SIZE, SIZE);
  var tctx = setupCanvas(tlCanvas, SIZE, TL_H), tlHeight = TL_H;

  // agent checkboxes
  D.agents.forEach(function (a, i) {
    var box = el("input", { type: "checkbox", id: "agent-" + i, value: String(i) });
    box.checked = state.agents.indexOf(i) >= 0;
    box.addEventListener("change", function () {
      var chosen = [];
      D.agents.forEach(function (_, k) { if (document.getElementById("agent-" + k).checked) chosen.push(k); });
      setAgents(chosen);
    });
    agentsBox.appendChild(el("label", { "for": "agent-" + i }, [box, swatch(a.color), a.label]));
  });
  if (D.groups.length) {
    var legend = el("div", { className: "note" }, ["groups: "]);
    D.groups.forEach(function (g) { legend.appendChild(swatch(g.color)); legend.appendChild(document.createTextNode(g.name + " ")); });
    agentsBox.appendChild(legend);
  }
  agentsBox.appendChild(el("div", { className: "note", text: "click an agent in the world to pick it (shift-click: add it)" }));

  // source radios (actor, critic + head, importance)
  function radio(id, label, enabled) {
    var r = el("input", { type: "radio", name: "source", id: "source-" + id, value: id });
    r.disabled = !enabled;
    var lab = el("label", { "for": "source-" + id, className: enabled ? "" : "off" }, [r, " " + label]);
    sourceBox.appendChild(lab);
    r.addEventListener("change", function () { if (r.checked) setSource(id === "critic" ? headSelect.value : id); });
    return r;
  }
  var heads = D.sources.filter(function (s) { return /^critic-\d+$/.test(s.id); });
  var radios = {
    actor: radio("actor", sourceById.actor.label, true),
    critic: radio("critic", "critic attention" + (sourceById.critic ? "" : " (not in this episode)"), !!sourceById.critic),
  };
  var headSelect = el("select", { id: "head", "aria-label": "critic head" });
  headSelect.appendChild(el("option", { value: "critic", text: "mean of " + heads.length + " heads" }));
  heads.forEach(function (s) { headSelect.appendChild(el("option", { value: s.id, text: "head " + s.id.split("-")[1] })); });
  headSelect.addEventListener("change", function () { radios.critic.checked = true; setSource(headSelect.value); });
  if (sourceById.critic) sourceBox.appendChild(el("div", { style: "margin-left: 22px" }, [headSelect]));
  radios.importance = radio("importance", sourceById.importance ? sourceById.importance.label :
                            "importance (not in this episode)", !!sourceById.importance);
  radios.actor.checked = true;
  sourceBox.appendChild(el("div", { className: "note", text: "ignored: a key of exactly zero weight (dashed, ×)" +
    (D.mismatch ? "; ▲ on the timeline: the most-attended key is not the most important one" : "") }));

  // ------------------------------------------------------------------------------ geometry
  var view = D.view, scale = SIZE / (2 * view[2]);
  function toCanvas(x, y) { return [(x - (view[0] - view[2])) * scale, (view[1] + view[2] - y) * scale]; }
  function agentsAt(s) { return D.agent_pos[s - 1]; }
  function landmarksAt(s) { return D.landmark_pos[s - 1]; }
  var MAX_WIDTH = 0.14 * view[2];  // world units for weight 1, as the PNG's arrows

  function sourceNow() { return sourceById[state.source]; }

  // The weights of agent i's keys at step s from source src: [{kind, index, value, ignored}]
  function keysOf(src, s, i) {
    var out = [];
    var row = src.agents[s - 1][i];
    for (var j = 0; j < N; j++) {
      if (j === i) continue;
      out.push({ kind: "agent", index: j, value: row[j], ignored: src.ignored ? src.ignored[s - 1][i][j] : false });
    }
    if (src.landmarks) {
      var lrow = src.landmarks[s - 1][i], lm = landmarksAt(s);
      for (var k = 0; k < L; k++) {
        if (!inArena(lm[k])) continue;
        out.push({ kind: "landmark", index: k, value: lrow[k],
                   ignored: src.landmark_ignored ? src.landmark_ignored[s - 1][i][k] : false });
      }
    }
    return out;
  }
  function rowScale(src, keys) {  // importance is drawn relative to the row's largest |value|
    if (src.kind !== "importance") return 1;
    var m = 0;
    keys.forEach(function (k) { m = Math.max(m, Math.abs(k.value)); });
    return m > 0 ? 1 / m : 0;
  }

  // ------------------------------------------------------------------------------ world
  function disc(ctx, p, r, fill, stroke, lw) {
    var c = toCanvas(p[0], p[1]);
    ctx.beginPath();
    ctx.arc(c[0], c[1], r * scale, 0, 2 * Math.PI);
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = lw; ctx.stroke(); }
  }
  function ring(ctx, p, r, color, dash) {
    var c = toCanvas(p[0], p[1]);
    ctx.save();
    ctx.setLineDash(dash);
    ctx.beginPath();
    ctx.arc(c[0], c[1], r * scale, 0, 2 * Math.PI);
    ctx.strokeStyle = color;
    ctx.lineWidth = 1.5;
    ctx.stroke();
    ctx.restore();
  }
  function label(ctx, x, y, text, color) {
    ctx.font = "11px sans-serif";
    var w = ctx.measureText(text).width + 6;
    ctx.fillStyle = "rgba(255,255,255,0.85)";
    ctx.fillRect(x - w / 2, y - 7, w, 14);
    ctx.fillStyle = color || "#000";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(text, x, y);
  }
  // An arrow from disc edge to disc edge, shaft width w (world units), as draw.py's _arrow.
  // With several agents chosen, each arrow moves off its centre line by `side` pixels (to its right), so
  // that the arrows i -> j and j -> i lie side by side instead of on top of each other.
  function shifted(a, b, side) {
    var len = Math.hypot(b[0] - a[0], b[1] - a[1]);
    if (!side || len < 1e-6) return [a, b];
    var nx = -(b[1] - a[1]) / len * side, ny = (b[0] - a[0]) / len * side;
    return [[a[0] + nx, a[1] + ny], [b[0] + nx, b[1] + ny]];
  }
  function arrow(ctx, start, end, r0, r1, w, color, hollow, side) {
    var dx = end[0] - start[0], dy = end[1] - start[1], dist = Math.hypot(dx, dy);
    if (dist > r0 + r1 + 1e-6) {
      var ux = dx / dist, uy = dy / dist;
      start = [start[0] + r0 * ux, start[1] + r0 * uy];
      end = [end[0] - r1 * ux, end[1] - r1 * uy];
    }
    var ab = shifted(toCanvas(start[0], start[1]), toCanvas(end[0], end[1]), side ? side(w * scale) : 0);
    var a = ab[0], b = ab[1];
    var len = Math.hypot(b[0] - a[0], b[1] - a[1]);
    var geom = { x0: a[0], y0: a[1], x1: b[0], y1: b[1], width_px: w * scale };
    if (len < 1e-6) return geom;
    var wp = w * scale, mw = MAX_WIDTH * scale;
    var headW = Math.max(2.2 * wp, 0.35 * mw), headL = Math.min(Math.max(1.4 * wp, 0.35 * mw), 0.5 * len);
    var ux2 = (b[0] - a[0]) / len, uy2 = (b[1] - a[1]) / len, nx = -uy2, ny = ux2;
    var hx = b[0] - headL * ux2, hy = b[1] - headL * uy2;
    if (wp > 0) {
      ctx.beginPath();
      ctx.moveTo(a[0] + nx * wp / 2, a[1] + ny * wp / 2);
      ctx.lineTo(hx + nx * wp / 2, hy + ny * wp / 2);
      ctx.lineTo(hx + nx * headW / 2, hy + ny * headW / 2);
      ctx.lineTo(b[0], b[1]);
      ctx.lineTo(hx - nx * headW / 2, hy - ny * headW / 2);
      ctx.lineTo(hx - nx * wp / 2, hy - ny * wp / 2);
      ctx.lineTo(a[0] - nx * wp / 2, a[1] - ny * wp / 2);
      ctx.closePath();
      if (hollow) { ctx.strokeStyle = color; ctx.lineWidth = 1.5; ctx.stroke(); }
      else { ctx.fillStyle = color; ctx.fill(); }
    }
    return geom;
  }
  function ignoredLine(ctx, start, end, r0, r1, side) {
    var dx = end[0] - start[0], dy = end[1] - start[1], dist = Math.hypot(dx, dy);
    if (dist > r0 + r1 + 1e-6) {
      var ux = dx / dist, uy = dy / dist;
      start = [start[0] + r0 * ux, start[1] + r0 * uy];
      end = [end[0] - r1 * ux, end[1] - r1 * uy];
    }
    var ab = shifted(toCanvas(start[0], start[1]), toCanvas(end[0], end[1]), side ? side(0) : 0);
    var a = ab[0], b = ab[1];
    ctx.save();
    ctx.setLineDash([4, 4]);
    ctx.strokeStyle = "#9a9a9a";
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(a[0], a[1]);
    ctx.lineTo(b[0], b[1]);
    ctx.stroke();
    ctx.restore();
    return { x0: a[0], y0: a[1], x1: b[0], y1: b[1], width_px: 0 };
  }

  function drawWorld() {
    var ctx = wctx, s = state.step, pos = agentsAt(s), lm = landmarksAt(s), src = sourceNow();
    ctx.clearRect(0, 0, SIZE, SIZE);
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, SIZE, SIZE);
    // trails: every state up to the one shown
    D.agents.forEach(function (a, i) {
      if (s < 2) return;
      ctx.beginPath();
      for (var t = 0; t < s; t++) {
        var c = toCanvas(D.agent_pos[t][i][0], D.agent_pos[t][i][1]);
        if (t === 0) ctx.moveTo(c[0], c[1]); else ctx.lineTo(c[0], c[1]);
      }
      ctx.strokeStyle = a.color;
      ctx.globalAlpha = 0.35;
      ctx.lineWidth = 2;
      ctx.stroke();
      ctx.globalAlpha = 1;
    });
    function landmarksLayer(above) {
      D.landmarks.forEach(function (l, k) {
        if (l.above === above && inArena(lm[k])) disc(ctx, lm[k], l.size, D.colors.landmark, null, 0);
      });
    }
    landmarksLayer(false);  // large landmarks (simple_tag's obstacles) below the agents
    D.agents.forEach(function (a, i) {
      var chosen = state.agents.indexOf(i) >= 0;
      disc(ctx, pos[i], a.size, a.color, "#000", chosen ? 2.5 : 0.8);
    });
    landmarksLayer(true);  // small ones above: a covered landmark shows as a dot inside the agent
    // cooperative scene: the target's landmark at the start (dashed) and where it ends (solid)
    var marks = [];
    if (D.scene && typeof D.scene.initial_landmark === "number") {
      var tc = D.agents[D.scene.target].color, big = 1.3 * Math.max.apply(null, D.agents.map(function (a) { return a.size; }));
      [[D.scene.initial_landmark, [3, 3], "start's nearest"], [D.scene.final_landmark, [], "ends here"]].forEach(function (m) {
        var r = Math.max(2.2 * D.landmarks[m[0]].size, big), c = toCanvas(lm[m[0]][0], lm[m[0]][1]);
        ring(ctx, lm[m[0]], r, tc, m[1]);  // outside an agent's disc on the landmark
        marks.push([c[0], c[1] + r * scale + 8, m[2], tc]);  // written after the arrows, above them
      });
    }
    // true partners of the chosen agents (dashed ring, as the PNG's mark)
    if (D.partners) {
      state.agents.forEach(function (i) {
        var p = D.partners[i];
        if (p !== null && p !== undefined) ring(ctx, pos[p], 1.9 * D.agents[p].size, "#000", [4, 3]);
      });
    }
    drawn = [];
    var side = state.agents.length > 1 ? function (wp) { return wp / 2 + 2; } : null;
    var along = state.agents.length > 1 ? 0.4 : 0.5;  // where the value is written: apart for i -> j and j -> i
    state.agents.forEach(function (i) {
      var keys = keysOf(src, s, i), k = rowScale(src, keys);
      keys.forEach(function (key) {
        var end = key.kind === "agent" ? pos[key.index] : lm[key.index];
        var r1 = key.kind === "agent" ? D.agents[key.index].size : D.landmarks[key.index].size;
        var geom, w = 0;
        if (key.ignored) {
          geom = ignoredLine(ctx, pos[i], end, D.agents[i].size, r1, side);
        } else {
          w = MAX_WIDTH * Math.abs(key.value) * k;
          var color = src.kind === "importance" ? D.colors.importance :
            (key.kind === "agent" ? D.colors.arrow : D.colors.landmark_arrow);
          geom = arrow(ctx, pos[i], end, D.agents[i].size, r1, w, color, src.kind === "importance" && key.value < 0, side);
        }
        drawn.push({ agent: i, kind: key.kind, index: key.index, key: key.kind === "agent" ? D.agents[key.index].name :
                     D.landmarks[key.index].name, value: key.value, ignored: key.ignored, width: w,
                     x0: geom.x0, y0: geom.y0, x1: geom.x1, y1: geom.y1, width_px: geom.width_px });
      });
    });
    drawn.forEach(function (d) {  // values on top of every arrow
      var mx = d.x0 + along * (d.x1 - d.x0), my = d.y0 + along * (d.y1 - d.y0);
      label(ctx, mx, my, d.ignored ? "×" : d.value.toFixed(2), d.ignored ? "#777" : "#000");
    });
    marks.forEach(function (m) { label(ctx, m[0], m[1], m[2], m[3]); });
    ctx.font = "12px sans-serif";
    ctx.fillStyle = "#000";
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    ctx.fillText("step " + s + "/" + T + " · " + src.label, 6, 6);
    worldCanvas.dataset.step = String(s);
    worldCanvas.dataset.source = state.source;
    worldCanvas.dataset.agents = state.agents.join(",");
  }

  // ------------------------------------------------------------------------------ timeline
  var DASHES = [[], [6, 3], [2, 2], [8, 3, 2, 3], [1, 3]];
  function focus() { return state.agents.length ? state.agents[0] : null; }
  function timelineX(s) { return TL_PAD.left + (T > 1 ? (s - 1) / (T - 1) : 0.5) * (SIZE - TL_PAD.left - TL_PAD.right); }
  function timelineStep(x) {
    var f = (x - TL_PAD.left) / (SIZE - TL_PAD.left - TL_PAD.right);
    return Math.max(1, Math.min(T, Math.round(1 + f * (T - 1))));
  }
  function series(src, i) {  // [{kind, index, values: [T]}] of agent i's keys
    var out = [];
    for (var j = 0; j < N; j++) if (j !== i) out.push({ kind: "agent", index: j, values: [] });
    if (src.landmarks) for (var k = 0; k < L; k++) out.push({ kind: "landmark", index: k, values: [] });
    for (var s = 1; s <= T; s++) {
      out.forEach(function (ser) {
        ser.values.push(ser.kind === "agent" ? src.agents[s - 1][i][ser.index] : src.landmarks[s - 1][i][ser.index]);
      });
    }
    return out;
  }
  function styleOf(ser) {  // each key's line: its colour, and a dash of its own among keys of one colour
    var seen = {};
    return ser.map(function (x) {
      var color = x.kind === "agent" ? D.agents[x.index].color : D.colors.landmark_arrow;
      seen[color] = (seen[color] || 0) + 1;
      return { color: color, dash: DASHES[(seen[color] - 1) % DASHES.length] };
    });
  }
  function legendLayout(ctx, ser) {  // [{x, y}] of each key's legend entry below the plot, and the height used
    ctx.font = "10px sans-serif";
    var x = TL_PAD.left, row = 0, out = [];
    ser.forEach(function (s) {
      var w = 24 + ctx.measureText(keyName(s.kind, s.index)).width + 12;
      if (x + w > SIZE - TL_PAD.right && x > TL_PAD.left) { x = TL_PAD.left; row++; }
      out.push({ x: x, y: TL_H + 2 + row * 14 });
      x += w;
    });
    return { at: out, height: ser.length ? (row + 1) * 14 + 4 : 0 };
  }
  function drawTimeline() {
    var i = focus(), src = sourceNow();
    var ser = i === null ? [] : series(src, i), styles = styleOf(ser), legend = legendLayout(tctx, ser);
    if (tlHeight !== TL_H + legend.height) { tlHeight = TL_H + legend.height; tctx = setupCanvas(tlCanvas, SIZE, tlHeight); }
    var ctx = tctx;
    ctx.clearRect(0, 0, SIZE, tlHeight);
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, SIZE, tlHeight);
    var note = document.getElementById("timeline-note");
    if (i === null) { note.textContent = "pick an agent to see its attention over time"; return; }
    var lo = 0, hi = 1;
    if (src.kind === "importance") {
      hi = 1e-12;
      ser.forEach(function (x) { x.values.forEach(function (v) { lo = Math.min(lo, v); hi = Math.max(hi, v); }); });
    }
    var y = function (v) { return TL_PAD.top + (hi - v) / (hi - lo) * (TL_H - TL_PAD.top - TL_PAD.bottom); };
    ctx.strokeStyle = "#ddd";
    ctx.lineWidth = 1;
    [lo, 0, hi].forEach(function (v) { ctx.beginPath(); ctx.moveTo(TL_PAD.left, y(v)); ctx.lineTo(SIZE - TL_PAD.right, y(v)); ctx.stroke(); });
    ctx.fillStyle = "#555";
    ctx.font = "10px sans-serif";
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    ctx.fillText(fmt(hi), TL_PAD.left - 4, y(hi));
    ctx.fillText(fmt(lo), TL_PAD.left - 4, y(lo));
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (var s = 1; s <= T; s += Math.max(1, Math.round(T / 10))) ctx.fillText(String(s), timelineX(s), TL_H - TL_PAD.bottom + 4);
    if (src.kind !== "importance" && N > 2 && !src.landmarks) {  // uniform attention
      ctx.save();
      ctx.setLineDash([1, 3]);
      ctx.strokeStyle = "#999";
      ctx.beginPath();
      ctx.moveTo(TL_PAD.left, y(1 / (N - 1)));
      ctx.lineTo(SIZE - TL_PAD.right, y(1 / (N - 1)));
      ctx.stroke();
      ctx.restore();
    }
    var partner = D.partners ? D.partners[i] : null;
    ser.forEach(function (x, n) {
      var thick = x.kind === "agent" && x.index === partner ? 3.5 : 1.6;
      ctx.save();
      ctx.setLineDash(styles[n].dash);
      ctx.strokeStyle = styles[n].color;
      ctx.lineWidth = thick;
      ctx.beginPath();
      x.values.forEach(function (v, t) { if (t === 0) ctx.moveTo(timelineX(t + 1), y(v)); else ctx.lineTo(timelineX(t + 1), y(v)); });
      ctx.stroke();
      var at = legend.at[n];  // the legend entry: a piece of the line and the key's name
      ctx.beginPath();
      ctx.moveTo(at.x, at.y + 6);
      ctx.lineTo(at.x + 20, at.y + 6);
      ctx.stroke();
      ctx.restore();
      ctx.fillStyle = "#333";
      ctx.font = "10px sans-serif";
      ctx.textAlign = "left";
      ctx.textBaseline = "middle";
      ctx.fillText(keyName(x.kind, x.index), at.x + 24, at.y + 6);
    });
    // ignored keys: a grey × at zero
    ctx.strokeStyle = "#777";
    ctx.lineWidth = 1;
    for (var t = 1; t <= T; t++) {
      keysOf(src, t, i).forEach(function (key) {
        if (!key.ignored) return;
        var cx = timelineX(t), cy = y(0);
        ctx.beginPath(); ctx.moveTo(cx - 3, cy - 3); ctx.lineTo(cx + 3, cy + 3); ctx.moveTo(cx + 3, cy - 3); ctx.lineTo(cx - 3, cy + 3); ctx.stroke();
      });
    }
    // marks: mismatch (triangle at the top), contact of this agent in the state shown (square at the bottom)
    for (t = 1; t <= T; t++) {
      if (D.mismatch && D.mismatch[t - 1][i]) {
        ctx.fillStyle = D.colors.mismatch;
        ctx.beginPath();
        ctx.moveTo(timelineX(t) - 4, 2); ctx.lineTo(timelineX(t) + 4, 2); ctx.lineTo(timelineX(t), 10);
        ctx.closePath(); ctx.fill();
      }
      if (inContact(t, i)) {
        ctx.fillStyle = "#000";
        ctx.fillRect(timelineX(t) - 2.5, TL_H - TL_PAD.bottom - 5, 5, 5);
      }
    }
    ctx.strokeStyle = "#000";
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(timelineX(state.step), TL_PAD.top - 4);
    ctx.lineTo(timelineX(state.step), TL_H - TL_PAD.bottom);
    ctx.stroke();
    tlCanvas.dataset.agent = String(i);
    tlCanvas.dataset.step = String(state.step);
    note.textContent = agentName(i) + ": " + src.label + " over time (click to jump; ■ in contact" +
      (D.mismatch ? "; ▲ most-attended ≠ most important" : "") + (partner !== null && partner !== undefined ?
      "; thick line: true partner " + agentName(partner) : "") + ")";
  }
  function inContact(s, i) {
    return D.contacts[s - 1].some(function (pair) { return pair[0] === i || pair[1] === i; });
  }

  // ------------------------------------------------------------------------------ side panels
  function drawKeys() {
    var i = focus(), src = sourceNow(), s = state.step;
    keysDiv.innerHTML = "";
    if (i === null) { keysDiv.appendChild(el("div", { className: "note", text: "no agent picked" })); return; }
    document.getElementById("keys-legend").textContent = agentName(i) + " at step " + s;
    var keys = keysOf(src, s, i), best = -Infinity;
    keys.forEach(function (k) { if (!k.ignored) best = Math.max(best, Math.abs(k.value)); });
    var rows = [el("tr", {}, [el("th", { text: "key" }), el("th", { text: src.label.split(" (")[0] }), el("th", { text: "" })])];
    keys.forEach(function (k) {
      var tags = [];
      if (k.ignored) tags.push("ignored");
      if (!k.ignored && Math.abs(k.value) === best && best > 0) tags.push(src.kind === "importance" ? "most important" : "most attended");
      if (k.kind === "agent" && D.partners && D.partners[i] === k.index) tags.push("true partner");
      var color = k.kind === "agent" ? D.agents[k.index].color : D.colors.landmark;
      var tr = el("tr", { "data-kind": k.kind, "data-index": String(k.index), "data-value": String(k.value),
                          "data-ignored": String(!!k.ignored), className: k.ignored ? "ignored" : (tags.indexOf("most attended") >= 0 || tags.indexOf("most important") >= 0 ? "top" : "") },
                  [el("td", {}, [swatch(color), keyName(k.kind, k.index)]), el("td", { className: "num", text: fmt(k.value) }),
                   el("td", { text: tags.join(", ") })]);
      rows.push(tr);
    });
    keysDiv.appendChild(el("table", { id: "keys-table" }, rows));
    var extra = [];
    if (D.mismatch && D.mismatch[s - 1][i]) extra.push(el("div", { className: "warn", id: "mismatch-note", text: "the most-attended key is not the most important one at this step" }));
    if (D.rewards) extra.push(el("div", { className: "note", text: "reward at this step: " + fmt(D.rewards[s - 1][i]) + (D.actions ? "; action " + actionText(D.actions[s - 1][i]) : "") }));
    var here = D.contacts[s - 1].map(function (p) { return agentName(p[0]) + "–" + agentName(p[1]); });
    if (here.length) extra.push(el("div", { className: "note", text: "in contact: " + here.join(", ") }));
    extra.forEach(function (e) { keysDiv.appendChild(e); });
  }

  function drawFacts() {
    var items = [];
    function add(term, value) { if (value !== null && value !== undefined && value !== "") items.push(el("dt", { text: term }), el("dd", {}, [value])); }
    var m = D.meta;
    add("variant", m.variant);
    add("scenario", m.scenario);
    add("policy", m.checkpoint || (m.pretrained ? "pretrained " + m.pretrained : null));
    add("seed", D.seed === null ? null : String(D.seed));
    add("steps", String(T) + ", " + N + " agents" + (L ? ", " + L + " landmarks" : ""));
    if (D.returns) {
      var team = D.returns.reduce(function (a, b) { return a + b; }, 0);
      add("returns", D.agents.map(function (a, i) { return a.label + " " + fmt(D.returns[i]); }).join(", ") + "; sum " + fmt(team));
    }
    var contactSteps = [], spawn = D.contacts[0].map(function (p) { return agentName(p[0]) + "–" + agentName(p[1]); });
    for (var s = 2; s <= T; s++) if (D.contacts[s - 1].length) contactSteps.push(s);
    add("collisions", (contactSteps.length ? "agents in contact at steps " + contactSteps.join(", ") : "no agents in contact after the start") +
      (spawn.length ? "; overlapping at spawn (step 1): " + spawn.join(", ") : "") +
      (D.contacts[T].length ? "; in contact in the final state" : ""));
    if (D.scene) {
      var sc = D.scene;
      add("cooperative scene", agentName(sc.target) + " ends at landmark_" + sc.final_landmark + ", not landmark_" +
          sc.initial_landmark + " (nearest at its start, dashed ring), which " + agentName(sc.taker) + " takes" +
          (typeof sc.score === "number" ? " (score " + fmt(sc.score) + ")" : ""));
    }
    if (D.partners) {
      var pairs = [];
      D.partners.forEach(function (p, i) { if (p !== null && p !== undefined) pairs.push(agentName(i) + " → " + agentName(p)); });
      add("true partners", pairs.join(", ") + " (dashed ring around the chosen agent's)");
    }
    if (m.ground_truth && m.ground_truth.actor) {
      var gt = [];
      ["actor", "critic"].forEach(function (which) {
        Object.keys(m.ground_truth[which] || {}).forEach(function (g) {
          gt.push(which + " attention of the " + g + " agents on their partner " + fmt(m.ground_truth[which][g].mean_attention.mean));
        });
      });
      add("partner attention", gt.join("; ") + " (uniform " + fmt(m.ground_truth.uniform) + ")");
    }
    if (D.mismatch) {
      var n = 0, tot = 0;
      D.mismatch.forEach(function (row) { row.forEach(function (v) { tot++; if (v) n++; }); });
      add("attention vs importance", "the most-attended key is not the most important one in " + n + " of " + tot + " (step, agent) pairs");
    }
    add("command", m.command ? el("code", { text: m.command }) : null);
    add("format", D.format);
    factsBox.appendChild(el("dl", {}, items));
  }

  // ------------------------------------------------------------------------------ state changes
  function redraw() {
    slider.value = String(state.step);
    stepLabel.textContent = "step " + state.step + " / " + T;
    D.agents.forEach(function (_, k) { document.getElementById("agent-" + k).checked = state.agents.indexOf(k) >= 0; });
    drawWorld();
    drawTimeline();
    drawKeys();
  }
  function setStep(s) { state.step = Math.max(1, Math.min(T, Math.round(Number(s)))); redraw(); }
  function setSource(id) {
    if (!sourceById[id]) throw new Error("no attention source " + id + " in this episode");
    state.source = id;
    var kind = id.indexOf("critic") === 0 ? "critic" : id;
    radios[kind].checked = true;
    if (kind === "critic") headSelect.value = id;
    redraw();
  }
  function setAgents(list) {
    state.agents = list.filter(function (i, k) { return i >= 0 && i < N && list.indexOf(i) === k; });
    redraw();
  }
  function play(on) {
    state.playing = on;
    playButton.textContent = on ? "Pause" : "Play";
    if (timer) { clearInterval(timer); timer = null; }
    if (on) {
      if (state.step >= T) setStep(1);
      timer = setInterval(function () {
        if (state.step >= T) { play(false); return; }
        setStep(state.step + 1);
      }, 500 / state.speed);
    }
  }

  slider.addEventListener("input", function () { setStep(slider.value); });
  playButton.addEventListener("click", function () { play(!state.playing); });
  speedSelect.addEventListener("change", function () { state.speed = Number(speedSelect.value); if (state.playing) play(true); });
  document.addEventListener("keydown", function (e) {
    var tag = e.target && e.target.tagName, type = tag === "INPUT" ? e.target.type : "";
    // controls that handle their own keys: the slider, the radios, the selects; space on a box or a button
    if (tag === "SELECT" || tag === "TEXTAREA" || type === "range" || type === "radio" || type === "text") return;
    if ((tag === "INPUT" || tag === "BUTTON") && e.key === " ") return;
    if (e.key === "ArrowRight") { setStep(state.step + 1); e.preventDefault(); }
    else if (e.key === "ArrowLeft") { setStep(state.step - 1); e.preventDefault(); }
    else if (e.key === "Home") { setStep(1); e.preventDefault(); }
    else if (e.key === "End") { setStep(T); e.preventDefault(); }
    else if (e.key === " ") { play(!state.playing); e.preventDefault(); }
  });
  tlCanvas.addEventListener("click", function (e) {
    var r = tlCanvas.getBoundingClientRect();
    setStep(timelineStep(e.clientX - r.left));
  });

  // hover: the arrow (or the entity) under the pointer
  function segmentDistance(px, py, d) {
    var vx = d.x1 - d.x0, vy = d.y1 - d.y0, l2 = vx * vx + vy * vy;
    var t = l2 > 0 ? Math.max(0, Math.min(1, ((px - d.x0) * vx + (py - d.y0) * vy) / l2)) : 0;
    return Math.hypot(px - (d.x0 + t * vx), py - (d.y0 + t * vy));
  }
  function hit(px, py) {
    var best = null, bestD = Infinity;
    drawn.forEach(function (d) {
      var dist = segmentDistance(px, py, d);
      if (dist <= Math.max(d.width_px / 2, 4) && dist < bestD) { best = d; bestD = dist; }
    });
    if (best) {
      var src = sourceNow();
      return agentName(best.agent) + " → " + keyName(best.kind, best.index) + ": " + fmt(best.value) +
        (best.ignored ? " — ignored (weight exactly 0)" : "") + " (" + src.label + ")";
    }
    var s = state.step, pos = agentsAt(s), lm = landmarksAt(s);
    for (var i = 0; i < N; i++) {
      var c = toCanvas(pos[i][0], pos[i][1]);
      if (Math.hypot(px - c[0], py - c[1]) <= D.agents[i].size * scale) return agentName(i) + " (" + pos[i][0].toFixed(2) + ", " + pos[i][1].toFixed(2) + ")";
    }
    for (var k = 0; k < L; k++) {
      var q = toCanvas(lm[k][0], lm[k][1]);
      if (inArena(lm[k]) && Math.hypot(px - q[0], py - q[1]) <= Math.max(D.landmarks[k].size * scale, 4)) return D.landmarks[k].label;
    }
    return null;
  }
  function agentAt(px, py) {
    var pos = agentsAt(state.step);
    for (var i = N - 1; i >= 0; i--) {
      var c = toCanvas(pos[i][0], pos[i][1]);
      if (Math.hypot(px - c[0], py - c[1]) <= D.agents[i].size * scale) return i;
    }
    return null;
  }
  function showTip(text, x, y) {
    if (!text) { tooltip.hidden = true; return; }
    tooltip.textContent = text;
    tooltip.hidden = false;
    tooltip.style.left = (x + 14) + "px";
    tooltip.style.top = (y + 10) + "px";
  }
  worldCanvas.addEventListener("mousemove", function (e) {
    var r = worldCanvas.getBoundingClientRect(), px = e.clientX - r.left, py = e.clientY - r.top;
    showTip(hit(px, py), worldCanvas.offsetLeft + px, worldCanvas.offsetTop + py);
  });
  worldCanvas.addEventListener("mouseleave", function () { showTip(null); });
  worldCanvas.addEventListener("click", function (e) {
    var r = worldCanvas.getBoundingClientRect(), i = agentAt(e.clientX - r.left, e.clientY - r.top);
    if (i === null) return;
    if (e.shiftKey) setAgents(state.agents.indexOf(i) >= 0 ? state.agents.filter(function (k) { return k !== i; }) : state.agents.concat([i]));
    else setAgents([i]);
  });
  tlCanvas.addEventListener("mousemove", function (e) {
    var i = focus();
    if (i === null) return;
    var r = tlCanvas.getBoundingClientRect(), s = timelineStep(e.clientX - r.left), src = sourceNow();
    var parts = keysOf(src, s, i).map(function (k) { return keyName(k.kind, k.index) + " " + (k.ignored ? "ignored" : fmt(k.value)); });
    showTip("step " + s + ": " + parts.join(", "), tlCanvas.offsetLeft + e.clientX - r.left, tlCanvas.offsetTop + e.clientY - r.top);
  });
  tlCanvas.addEventListener("mouseleave", function () { showTip(null); });

  drawFacts();
  redraw();
  window.viewer = {
    data: D, state: state, setStep: setStep, setSource: setSource, setAgents: setAgents, play: play,
    drawn: function () { return drawn.map(function (d) { return Object.assign({}, d); }); },
    toCanvas: toCanvas, timelineX: timelineX,
  };
  document.body.dataset.ready = "true";
})();
