// tnr-air pilot console. Plain JavaScript, served by tnr-air itself: no internet, no build step.
// Live: a WebSocket pushes updates; after drawing one the page answers "ready" and the server sends the
// newest state next (a slow page skips frames, nothing queues). Replay: the log's steps are fetched once and
// a slider moves through them.
"use strict";

const token = new URLSearchParams(location.search).get("token");
const query = token ? "?token=" + encodeURIComponent(token) : "";
const $ = (id) => document.getElementById(id);
const view = { route: null, phase: "connecting", live: false, ended: null, trail: [], lastNode: null };
const stats = { frames: 0, times: [], delayMs: null };

function fmt(v, digits, unit) {
  return v === null || v === undefined ? "-" : v.toFixed(digits) + (unit || "");
}

function setPhase(phase) {
  view.phase = phase;
  document.body.dataset.phase = phase;
  $("phase").textContent = phase;
  const canPress = view.live && !view.ended && phase !== "idle";
  $("land").disabled = !canPress;
  $("take_over").disabled = !canPress;
  $("return").disabled = !canPress || phase !== "repeat";
}

function badge(id, text, cls) {
  const el = $(id);
  el.textContent = text;
  el.className = "badge" + (cls ? " " + cls : "");
}

// --- the route from above ---------------------------------------------------------------------------------
// node xy are NED metres (x north, y east): drawn with north up and east to the right
function mapTransform(canvas) {
  const xy = view.route && view.route.xy_m.length ? view.route.xy_m : [[0, 0]];
  let minN = Infinity, maxN = -Infinity, minE = Infinity, maxE = -Infinity;
  for (const [n, e] of xy) { minN = Math.min(minN, n); maxN = Math.max(maxN, n); minE = Math.min(minE, e); maxE = Math.max(maxE, e); }
  const pad = 2, span = Math.max(maxN - minN, maxE - minE, 1) + 2 * pad;
  const scale = Math.min(canvas.width, canvas.height) / span;
  const cN = (minN + maxN) / 2, cE = (minE + maxE) / 2;
  return (n, e) => [canvas.width / 2 + (e - cE) * scale, canvas.height / 2 - (n - cN) * scale];
}

function alongRoute(d) {
  const r = view.route;
  if (!r || !r.distances_m.length || d === null || d === undefined) return null;
  const ds = r.distances_m, xy = r.xy_m;
  if (d <= ds[0]) return xy[0];
  if (d >= ds[ds.length - 1]) return xy[xy.length - 1];
  let lo = 0, hi = ds.length - 1;
  while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (ds[mid] <= d) lo = mid; else hi = mid; }
  const f = (d - ds[lo]) / Math.max(ds[hi] - ds[lo], 1e-9);
  return [xy[lo][0] + f * (xy[hi][0] - xy[lo][0]), xy[lo][1] + f * (xy[hi][1] - xy[lo][1])];
}

function drawMap(state) {
  const c = $("map"), g = c.getContext("2d");
  g.fillStyle = "#000"; g.fillRect(0, 0, c.width, c.height);
  if (!view.route) return;
  const T = mapTransform(c);
  g.strokeStyle = "#8fb3ff"; g.lineWidth = 2; g.beginPath();
  view.route.xy_m.forEach(([n, e], i) => { const [x, y] = T(n, e); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
  g.stroke();
  g.fillStyle = "#8fb3ff";
  for (const [n, e] of view.route.xy_m) { const [x, y] = T(n, e); g.fillRect(x - 1.5, y - 1.5, 3, 3); }
  if (!state) return;
  if (view.trail.length > 1) {
    g.strokeStyle = "#66bb6a88"; g.lineWidth = 1; g.beginPath();
    view.trail.forEach(([n, e], i) => { const [x, y] = T(n, e); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
    g.stroke();
  }
  g.fillStyle = "#ffca2866";
  for (const d of state.particles_m || []) {
    const p = alongRoute(d); if (!p) continue;
    const [x, y] = T(p[0], p[1]); g.fillRect(x - 2, y - 2, 4, 4);
  }
  const est = alongRoute(state.distance_m);
  if (est && state.mode !== "teaching") {
    const [x, y] = T(est[0], est[1]);
    g.fillStyle = "#ef5350"; g.beginPath(); g.arc(x, y, 7, 0, 2 * Math.PI); g.fill();
  }
  if (state.true_xy_m && state.true_xy_m[0] !== null) {
    const [x, y] = T(state.true_xy_m[0], state.true_xy_m[1]);
    g.strokeStyle = "#66bb6a"; g.lineWidth = 2; g.beginPath(); g.arc(x, y, 6, 0, 2 * Math.PI); g.stroke();
  }
}

// --- images -----------------------------------------------------------------------------------------------
function drawBitmap(id, bitmap) {
  const c = $(id), g = c.getContext("2d");
  if (c.width !== bitmap.width || c.height !== bitmap.height) { c.width = bitmap.width; c.height = bitmap.height; }
  g.drawImage(bitmap, 0, 0);
  if (bitmap.close) bitmap.close();
}

const taught = { bitmap: null };
function drawTaught(state) {
  const c = $("taught"), g = c.getContext("2d");
  if (!taught.bitmap) return;
  g.drawImage(taught.bitmap, 0, 0, c.width, c.height);
  if (!state || state.dx_px === null || state.dx_px === undefined) return;
  // the camera sees the taught view shifted by (dx, dy): arrow from the centre to where the centre went
  const cx = c.width / 2, cy = c.height / 2, x = cx + state.dx_px, y = cy + state.dy_px;
  g.strokeStyle = "#ffca28"; g.lineWidth = 3;
  g.strokeRect(state.dx_px, state.dy_px, c.width, c.height);
  g.beginPath(); g.moveTo(cx, cy); g.lineTo(x, y); g.stroke();
  g.fillStyle = "#ffca28"; g.beginPath(); g.arc(x, y, 5, 0, 2 * Math.PI); g.fill();
  g.font = "bold 18px system-ui"; g.fillText(`dx ${state.dx_px.toFixed(1)} px  dy ${state.dy_px.toFixed(1)} px`, 10, 24);
}

function setTaughtBitmap(bitmap) {
  const c = $("taught");
  if (c.width !== bitmap.width || c.height !== bitmap.height) { c.width = bitmap.width; c.height = bitmap.height; }
  if (taught.bitmap && taught.bitmap.close) taught.bitmap.close();
  taught.bitmap = bitmap;
}

function cameraShown(state) {
  const now = performance.now();
  stats.frames += 1;
  stats.times.push(now);
  while (stats.times.length && now - stats.times[0] > 2000) stats.times.shift();
  if (state && state.wall_s) stats.delayMs = Date.now() - state.wall_s * 1000;
  const fps = stats.times.length > 1 ? (stats.times.length - 1) * 1000 / (now - stats.times[0]) : 0;
  document.body.dataset.frames = stats.frames;
  document.body.dataset.fps = fps.toFixed(1);
  if (stats.delayMs !== null) document.body.dataset.delayMs = stats.delayMs.toFixed(0);
  if (view.live) badge("rate", `${fps.toFixed(0)} fps, ${stats.delayMs === null ? "-" : stats.delayMs.toFixed(0)} ms`, "dim");
}

// --- the numbers ------------------------------------------------------------------------------------------
function showState(state) {
  if (!state) return;
  if (state.phase && state.phase !== view.phase) setPhase(state.phase);
  const confirming = state.mode === "tracking" && state.confirmed === false;  // a fix not yet flown on
  badge("mode", confirming ? "tracking (confirming)" : state.mode || "-",
        (state.mode === "tracking" && !confirming) || state.mode === "teaching" ? "ok" : state.mode === "lost" ? "bad" : "warn");
  badge("confidence", "conf " + fmt(state.confidence, 2));
  badge("distance", fmt(state.distance_m, 1, " m") + (view.route && view.route.distances_m.length && state.mode !== "teaching"
    ? " / " + view.route.distances_m[view.route.distances_m.length - 1].toFixed(1) + " m" : ""));
  badge("battery", "battery " + fmt(state.battery_pct, 0, "%"), state.battery_pct !== null && state.battery_pct < 25 ? "bad" : "");
  badge("altitude", "alt " + fmt(state.altitude_m, 1, " m"));
  badge("link", state.link_ok === false ? "link LOST" : state.link_ok ? "link ok" : "link -", state.link_ok === false ? "bad" : state.link_ok ? "ok" : "");
  const c = state.command || {};
  $("cmd-forward").textContent = fmt(c.forward_m_s, 2, " m/s");
  $("cmd-climb").textContent = fmt(c.climb_m_s, 2, " m/s");
  $("cmd-yaw").textContent = fmt(c.yaw_rate_deg_s, 1, " °/s");
  $("cmd-right").textContent = fmt(c.right_m_s, 2, " m/s");
  const lat = state.lateral;
  // right of the taught path is positive; an estimate not certain enough is shown but not steered by
  $("lateral").textContent = !lat || lat.offset_m === null ? (lat ? lat.status : "-")
    : `${(100 * lat.offset_m).toFixed(0)} cm ${lat.offset_m >= 0 ? "right" : "left"} ± ${(100 * lat.std_m).toFixed(0)} cm` +
      (lat.usable ? "" : " (not used)");
  if (lat && lat.offset_m !== null && lat.offset_m !== undefined) document.body.dataset.lateral = lat.offset_m.toFixed(3);
  $("direction").textContent = state.reverse ? "back to the start" : (state.mode === "teaching" ? "-" : "along the route");
  document.body.dataset.reverse = state.reverse ? "1" : "0";
  $("cmd-action").textContent = state.action || (state.mode === "teaching" ? "pilot" : "-");
  $("cmd-clamped").textContent = state.clamped ? "yes: limited by the safety layer" : "no";
  $("cmd-clamped").className = state.clamped ? "clamped" : "";
  $("match").textContent = state.node === undefined ? "-" : `${state.node} / ${fmt(state.similarity, 2)}` +
    (state.experience ? ` / learned view ${state.experience}` : " / taught view") +
    (state.learned ? ` (${state.learned} ${state.learned_experience})` : "");
  $("reasons").textContent = (state.reasons || []).join("; ");
  if (state.teach) {
    $("teach-nodes").textContent = state.teach.nodes;
    $("teach-spacing").textContent = fmt(state.teach.last_spacing_m, 2, " m");
    $("captured-label").textContent = state.teach.nodes ? "(node " + (state.teach.nodes - 1) + ")" : "";
  }
  if (state.node !== undefined) $("taught-label").textContent = "(node " + state.node + ")";
  if (state.true_xy_m && state.true_xy_m[0] !== null) {
    const last = view.trail[view.trail.length - 1];
    if (!last || Math.hypot(last[0] - state.true_xy_m[0], last[1] - state.true_xy_m[1]) > 0.05) view.trail.push(state.true_xy_m);
    if (view.trail.length > 5000) view.trail.splice(0, view.trail.length - 5000);
  }
  if (state.distance_m !== null && state.distance_m !== undefined) document.body.dataset.distance = state.distance_m.toFixed(3);
  if (state.altitude_m !== null && state.altitude_m !== undefined) document.body.dataset.altitude = state.altitude_m.toFixed(2);
  drawMap(state);
  drawTaught(state);
}

function showRequests(msg) {
  const banner = $("banner");
  const names = { land: "LAND", take_over: "PILOT TAKES OVER", return: "RETURN" };
  if (msg.outcomes && msg.outcomes.length) {
    const o = msg.outcomes[msg.outcomes.length - 1];
    $("outcome").textContent = `${names[o.request]}: ${o.outcome}`;
    banner.textContent = `${names[o.request]} done: ${o.outcome}`;
    banner.className = "banner";
    document.body.dataset.outcome = o.request;
  } else if (msg.pending) {
    banner.textContent = `${names[msg.pending]} requested: waiting for the vehicle ...`;
    banner.className = "banner pending";
  }
  if (msg.state && msg.state.ended && !(msg.outcomes && msg.outcomes.length)) {
    banner.textContent = "flight over: " + msg.state.ended;
    banner.className = "banner over";
  }
  if (msg.state && msg.state.ended && !view.ended) { view.ended = msg.state.ended; setPhase(view.phase); }
}

// --- live -------------------------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + query);
  ws.binaryType = "arraybuffer";
  let current = null, waiting = 0, work = [];
  const finish = () => {
    Promise.all(work).then(() => {
      showState(current.state);
      showRequests(current);
      if (ws.readyState === WebSocket.OPEN) ws.send("ready");
    });
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const msg = JSON.parse(ev.data);
      if (msg.type === "hello") {
        view.route = msg.route; view.live = msg.live;
        setPhase(msg.phase);
        if (!msg.live) startReplay();
        drawMap(null);
        return;
      }
      current = msg; waiting = msg.images.length; work = [];
      if (!waiting) finish();
      return;
    }
    const head = new DataView(ev.data, 0, 5), kind = head.getUint8(0);
    const blob = new Blob([ev.data.slice(5)], { type: "image/jpeg" });
    const state = current && current.state;
    work.push(createImageBitmap(blob).then((bmp) => {
      if (kind === 1) { drawBitmap("camera", bmp); cameraShown(state); }
      else if (kind === 2) setTaughtBitmap(bmp);
      else drawBitmap("captured", bmp);
    }).catch(() => {}));
    waiting -= 1;
    if (waiting === 0) finish();
  };
  ws.onclose = () => {
    badge("rate", "disconnected", "bad");
    if (view.live && !view.ended) setTimeout(connect, 1000);
  };
}

async function press(kind) {
  if (!view.live || view.ended) return;
  const headers = { "X-TNR-Console": "1" };
  if (token) headers["X-Console-Token"] = token;
  $("banner").textContent = { land: "LAND", take_over: "PILOT TAKES OVER", return: "RETURN" }[kind] + " sent ...";
  $("banner").className = "banner pending";
  try {
    const r = await fetch("/api/" + kind + query, { method: "POST", headers });
    if (!r.ok) throw new Error(r.status + " " + (await r.text()));
  } catch (e) {
    $("banner").textContent = "the request did not go through: " + e.message;
    $("banner").className = "banner over";
  }
}

$("land").addEventListener("click", () => press("land"));
$("take_over").addEventListener("click", () => press("take_over"));
$("return").addEventListener("click", () => press("return"));
document.addEventListener("keydown", (ev) => {
  if (ev.repeat || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  if (ev.key === "l" || ev.key === "L") press("land");
  else if (ev.key === "p" || ev.key === "P") press("take_over");
  else if ((ev.key === "r" || ev.key === "R") && view.phase === "repeat") press("return");
});

// --- replay -----------------------------------------------------------------------------------------------
const replay = { log: null, image: -1, node: null };
async function startReplay() {
  $("replay").classList.remove("hidden");
  const r = await fetch("/replay/log" + query);
  replay.log = await r.json();
  view.route = replay.log.route;
  $("phase").textContent = "replay " + replay.log.name;
  if (replay.log.ended) {  // a log cut off by a crash, or damaged: the replay ends where the log does
    $("banner").textContent = "flight log " + replay.log.ended;
    $("banner").className = "banner over";
  }
  const slider = $("slider");
  slider.max = replay.log.steps.length - 1;
  slider.addEventListener("input", () => showReplayStep(+slider.value));
  showReplayStep(0);
}

function lastAtOrBefore(times, t) {
  let lo = 0, hi = times.length - 1, best = -1;
  while (lo <= hi) { const mid = (lo + hi) >> 1; if (times[mid] <= t + 1e-9) { best = mid; lo = mid + 1; } else hi = mid - 1; }
  return best;
}

async function showReplayStep(i) {
  const log = replay.log, state = log.steps[i];
  document.body.dataset.step = i;
  $("slider-label").textContent = `${fmt(state.t_s, 1, " s")} (step ${i + 1} of ${log.steps.length})`;
  view.trail = log.steps.slice(0, i + 1).map((s) => s.true_xy_m).filter((p) => p && p[0] !== null);
  const k = lastAtOrBefore(log.image_times_s, state.t_s);
  if (k >= 0 && k !== replay.image) {
    replay.image = k;
    const r = await fetch(`/replay/image/${k}${query}`);
    if (r.ok) drawBitmap("camera", await createImageBitmap(await r.blob()));
  }
  if (log.taught_images && state.node !== replay.node && state.node >= 0) {
    replay.node = state.node;
    const r = await fetch(`/route/image/${state.node}${query}`);
    if (r.ok) setTaughtBitmap(await createImageBitmap(await r.blob()));
  }
  showState({ ...state, phase: "replay" });
}

connect();
