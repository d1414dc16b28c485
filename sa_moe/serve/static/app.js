// sa-moe serve: the page's side of the protocol (sa_moe/serve/protocol.py). Plain JS, no build.
"use strict";
const $ = (id) => document.getElementById(id);
const state = window.saMoe = {
  ready: null, busy: false, closed: null, errors: [], blocks: 0, rows: {},
  heard: [], said: [], sentBlocks: 0, sentSamples: 0, audioOutChunks: 0, audioOutSamples: 0,
  framesFront: 0, framesWrist: 0, latency: [], answerMs: [], saved: [], ended: null, status: null,
};
const params = new URLSearchParams(location.search);
const token = params.get("token");
if (token) history.replaceState(null, "", location.pathname);  // keep it off the screen
const wsUrl = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" +
  (token ? "?token=" + encodeURIComponent(token) : "");
const ws = new WebSocket(wsUrl);
ws.binaryType = "arraybuffer";
let ctx = null, playAt = 0, micBuf = [], micLen = 0, resamplePos = 0, lastSample = 0;

function status(text, cls) { const s = $("status"); s.textContent = text; s.className = "pill " + (cls || ""); }
function banner(text, warn) {
  const b = $("banner"); b.hidden = !text; b.textContent = text || ""; b.className = warn ? "warn" : "";
}
function send(obj) { if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj)); }
function controls(on) {
  for (const id of ["reset", "save", "text", "send"]) $(id).disabled = !on;
  $("save").disabled = !on || !(state.ready && state.ready.save);
}

ws.onopen = () => status("connected", "ok");
ws.onclose = (e) => {
  state.closed = { code: e.code, reason: e.reason };
  controls(false); $("start-mic").disabled = $("start-text").disabled = true;
  if (!state.busy) status("closed" + (e.reason ? ": " + e.reason : ""), "bad");
};
ws.onmessage = (e) => {
  if (typeof e.data !== "string") return onBinary(e.data);
  const m = JSON.parse(e.data);
  const on = handlers[m.type];
  if (on) on(m);
};

const handlers = {
  ready(m) {
    state.ready = m;
    $("model").textContent = `${m.experiment} · ${m.checkpoint} · ${m.block_seconds} s blocks`;
    const sel = $("task");
    m.tasks.forEach((t, i) => {
      const o = document.createElement("option");
      o.value = i; o.textContent = t.suite ? `${t.suite} ${t.task}: ${t.name}` : t.name; sel.appendChild(o);
    });
    $("seed").max = m.max_seed;
    $("asr-note").textContent = m.asr ? `heard words: the ASR ${m.asr}` :
      "no ASR configured (serve.asr=DIR): microphone speech shows as <speech>; typed words are heard as typed";
    $("start-mic").disabled = $("start-text").disabled = false;
    $("text").maxLength = m.max_typed_chars;
    drawLatency();
  },
  busy(m) { state.busy = true; status("busy", "bad"); banner(m.message); },
  error(m) { state.errors.push(m.message); banner(m.message, !m.fatal); },
  episode(m) {
    state.ended = null; state.blocks = 0; state.latency = []; state.rows = {};
    $("instruction").textContent = `${m.name} (seed ${m.seed}): "${m.instruction}"`;
    $("timeline").replaceChildren(row("block", "heard", "said", "acting", "head"));
    banner(""); drawLatency();
  },
  block(m) {
    state.blocks += 1;
    const heard = m.heard.join(" / "), said = m.said;
    if (heard) state.heard.push(heard);
    if (said) state.said.push(said);
    const r = row(m.block, heard, said || "", m.cancelled ? "cancelled" : m.acting ? "acting" : "");
    state.rows[m.block] = r;
    $("timeline").appendChild(r); $("timeline").scrollTop = 1e9;
    const a = $("acting"); a.textContent = m.cancelled ? "cancelled" : m.acting ? "acting" : "idle";
    a.className = "pill " + (m.cancelled ? "bad" : m.acting ? "on" : "");
    if (m.answer_ms !== undefined) state.answerMs.push(m.answer_ms);
    state.latency.push({ block: m.block, model: m.model_ms, total: m.model_ms, limit: m.block_ms, filled: m.filled });
    if (m.filled) banner(`block ${m.block}: ${m.filled} microphone samples arrived too late: played as silence`, true);
    stats(m); drawLatency();
  },
  env(m) {
    const l = state.latency.find((x) => x.block === m.block);
    if (l) l.total = m.compute_ms;
    drawLatency();
  },
  heard(m) {
    state.heard.push(m.text);
    for (let b = m.first; b < m.end; b++) {
      const r = state.rows[b]; if (r) r.children[1].textContent = m.text;
    }
  },
  status(m) { state.status = m; banner(m.message); },
  ended(m) { state.ended = m; status(`episode ended: ${m.ended_by}`, m.success ? "ok" : ""); },
  saved(m) { state.saved.push(m); banner(`saved ${m.name}: ${m.files.join(", ")}`, true); },
};

function row(b, heard, said, act, cls) {
  const d = document.createElement("div"); d.className = "row " + (cls || "");
  for (const [t, c] of [[b, ""], [heard, "heard"], [said, "said"], [act, "act"]]) {
    const s = document.createElement("span"); s.textContent = t; s.className = c; d.appendChild(s);
  }
  return d;
}

function stats(m) {
  const a = m.audio_in || {};
  const ans = state.answerMs.length ? state.answerMs[state.answerMs.length - 1].toFixed(0) : "-";
  $("stats").textContent = `block ${m.block}: model ${m.model_ms.toFixed(0)} ms of ${m.block_ms} ms ` +
    `(rtf ${m.rtf.toFixed(2)}), answer left ${ans} ms after the block's last sample · ` +
    `mic: sent ${state.sentBlocks} blocks, filled ${a.filled || 0} samples in ${a.filled_blocks || 0} blocks, ` +
    `late ${a.late || 0}, skipped ${a.skipped_blocks || 0} · voice: ${state.audioOutChunks} chunks back`;
}

function drawLatency() {
  const c = $("latency"), g = c.getContext("2d"), w = c.width, h = c.height;
  g.clearRect(0, 0, w, h);
  const limit = state.ready ? state.ready.block_seconds * 1000 : 1000, top = limit * 1.25;
  const n = Math.max(60, state.latency.length), bw = w / n, show = state.latency.slice(-n);
  show.forEach((l, i) => {
    const y = (v) => h - Math.min(v, top) / top * h;
    g.fillStyle = l.total > limit ? "#c33" : "#bbb"; g.fillRect(i * bw, y(l.total), bw - 1, h - y(l.total));
    g.fillStyle = l.model > limit ? "#c33" : "#1565c0"; g.fillRect(i * bw, y(l.model), bw - 1, h - y(l.model));
    if (l.filled) { g.fillStyle = "#d80"; g.fillRect(i * bw, 0, bw - 1, 4); }
  });
  g.strokeStyle = "#000"; g.setLineDash([4, 3]); g.beginPath();
  const yl = h - limit / top * h; g.moveTo(0, yl); g.lineTo(w, yl); g.stroke(); g.setLineDash([]);
  g.fillStyle = "#000"; g.fillText(`${limit} ms block (blue: model, grey: + simulator)`, 4, yl - 3);
}

function onBinary(buf) {
  const v = new DataView(buf), kind = v.getUint8(0);
  const payload = buf.slice(5);
  if (kind === 1) return play(new Int16Array(payload));
  const img = $(kind === 2 ? "front" : "wrist");
  const old = img.src; img.src = URL.createObjectURL(new Blob([payload], { type: "image/jpeg" }));
  if (old.startsWith("blob:")) URL.revokeObjectURL(old);
  if (kind === 2) state.framesFront += 1; else state.framesWrist += 1;
}

function play(pcm) {
  state.audioOutChunks += 1; state.audioOutSamples += pcm.length;
  if (!ctx) return;
  const rate = state.ready.speech_rate || 16000, buf = ctx.createBuffer(1, pcm.length, rate);
  const ch = buf.getChannelData(0);
  for (let i = 0; i < pcm.length; i++) ch[i] = pcm[i] / 32768;
  const src = ctx.createBufferSource(); src.buffer = buf; src.connect(ctx.destination);
  playAt = Math.max(playAt, ctx.currentTime + 0.05); src.start(playAt); playAt += buf.duration;
}

// ---- the microphone: 16 kHz mono, one block per frame, each with its position in the stream
function pushMic(samples, rate) {
  let x = samples;
  if (rate !== 16000) {  // linear resampling to 16 kHz, phase kept across quanta
    const step = rate / 16000, out = [];
    let p = resamplePos;
    while (p < x.length) {
      const i = Math.floor(p), f = p - i, a = i === 0 ? lastSample : x[i - 1], b = x[i];
      out.push(a + (b - a) * f); p += step;
    }
    resamplePos = p - x.length; lastSample = x[x.length - 1]; x = Float32Array.from(out);
  }
  micBuf.push(x); micLen += x.length;
  const n = Math.round(state.ready.block_seconds * 16000);
  while (micLen >= n) {
    const block = new Float32Array(n); let off = 0;
    while (off < n) {
      const head = micBuf[0], take = Math.min(head.length, n - off);
      block.set(head.subarray(0, take), off); off += take;
      if (take === head.length) micBuf.shift(); else micBuf[0] = head.subarray(take);
    }
    micLen -= n;
    const frame = new ArrayBuffer(4 + 2 * n), dv = new DataView(frame);
    dv.setUint32(0, state.sentSamples, true);
    for (let i = 0; i < n; i++) dv.setInt16(4 + 2 * i, Math.max(-1, Math.min(1, block[i])) * 32767, true);
    if (ws.readyState === WebSocket.OPEN) ws.send(frame);
    state.sentSamples += n; state.sentBlocks += 1;
  }
}

// the seed box's value as the server takes it: an integer in 0..max_seed (typed values are not
// limited by the input's max), shown back in the box
function seedValue() {
  const max = state.ready ? state.ready.max_seed : 0;
  const v = Math.min(max, Math.max(0, Math.round(+$("seed").value || 0)));
  $("seed").value = v;
  return v;
}

async function start(mic) {
  $("start-mic").disabled = $("start-text").disabled = true;
  try { ctx = new AudioContext({ sampleRate: 16000 }); } catch (e) { ctx = new AudioContext(); }
  await ctx.resume();
  let stream = null;
  if (mic) {
    try {
      stream = await navigator.mediaDevices.getUserMedia({ audio: { channelCount: 1, echoCancellation: true } });
    } catch (e) {
      banner(`no microphone (${e.name}): type to speak instead`, true); mic = false;
    }
  }
  send({ type: "start", mic, task: +$("task").value, seed: seedValue() });
  controls(true);
  status(mic ? "live: microphone" : "live: typed words", "ok");
  if (!stream) return;
  await ctx.audioWorklet.addModule("/static/capture.js");
  const src = ctx.createMediaStreamSource(stream), node = new AudioWorkletNode(ctx, "sa-moe-capture");
  const mute = ctx.createGain(); mute.gain.value = 0;
  node.port.onmessage = (e) => pushMic(e.data, ctx.sampleRate);
  src.connect(node); node.connect(mute); mute.connect(ctx.destination);
}

document.addEventListener("DOMContentLoaded", () => {
  $("start-mic").onclick = () => start(true);
  $("start-text").onclick = () => start(false);
  $("reset").onclick = () => send({ type: "reset", task: +$("task").value, seed: seedValue() });
  $("save").onclick = () => send({ type: "save" });
  $("type-form").onsubmit = (e) => {
    e.preventDefault();
    const t = $("text").value.trim(); if (!t) return;
    send({ type: "text", text: t }); $("text").value = "";
  };
});
