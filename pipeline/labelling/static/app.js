// The labelling page: plays the two clips (JPEG strips of frames) in step, sends one answer per query.
"use strict";
const $ = (id) => document.getElementById(id);
const buttons = ["btn-left", "btn-equal", "btn-right", "btn-skip", "btn-replay"].map($);
let state = null, clips = null, timer = null, busy = false;

function setStatus(text) { $("status").textContent = text; }
function enable(on) { buttons.forEach((b) => { b.disabled = !on; }); }

function loadImage(url) {
  return new Promise((resolve, reject) => {
    const image = new Image();
    image.onload = () => resolve(image);
    image.onerror = () => reject(new Error("could not load " + url));
    image.src = url;
  });
}

function draw(frame) {
  const n = state.query.frames;
  for (const [side, image] of Object.entries(clips)) {
    const canvas = $(side), w = image.naturalWidth / n, h = image.naturalHeight;
    canvas.width = w; canvas.height = h;
    canvas.getContext("2d").drawImage(image, frame * w, 0, w, h, 0, 0, w, h);
  }
}

function play() {
  if (!clips) return;
  clearInterval(timer);
  let frame = 0;
  draw(frame);
  timer = setInterval(() => {
    frame += 1;
    if (frame >= state.query.frames) { clearInterval(timer); return; }
    draw(frame);
  }, 1000 / state.query.fps);
}

function show(next) {
  state = next;
  const q = state.query;
  if (!q) {
    clips = null; enable(false);
    const total = state.sessions.reduce((s, x) => s + x.total, 0);
    $("task").textContent = "-";
    $("progress").textContent = total ? "all " + total + " answered" : "no queries yet";
    setStatus(total ? "Done: every query is answered. Thank you!" : "Waiting for queries…");
    setTimeout(refresh, 1000);
    return;
  }
  $("task").textContent = state.task;
  $("progress").textContent = "query " + (state.answered + 1) + " of " + state.total + " (" + state.answered + " answered)";
  enable(false); clips = null;
  setStatus("rendering the clips…");
  const asked = q.query_id;
  Promise.all([loadImage(q.left), loadImage(q.right)]).then(([left, right]) => {
    if (!state.query || state.query.query_id !== asked) return;
    clips = { left: left, right: right };
    enable(true); setStatus("Which is better? (query " + asked + ")");
    play();
  }).catch((error) => { setStatus(error.message + "; retrying"); setTimeout(refresh, 2000); });
}

async function refresh() {
  const response = await fetch("/api/state");
  show(await response.json());
}

async function answer(label) {
  if (busy || !clips) return;
  busy = true; enable(false); clearInterval(timer);
  try {
    const response = await fetch("/api/answer", {
      // the token of this run of the server, from /api/state: a refused one (a restarted server) is renewed by refresh()
      method: "POST", headers: { "Content-Type": "application/json", "X-Rewardpipe-Token": state.token },
      body: JSON.stringify({ session: state.session, query_id: state.query.query_id, label: label }),
    });
    const body = await response.json();
    if (!response.ok) { setStatus("not saved: " + body.error); await refresh(); return; }
    show(body);
  } finally { busy = false; }
}

buttons.slice(0, 4).forEach((b) => b.addEventListener("click", () => answer(b.dataset.label)));
$("btn-replay").addEventListener("click", play);
const KEYS = { ArrowLeft: "left", a: "left", ArrowRight: "right", d: "right", ArrowDown: "equal", e: "equal", s: "skip" };
document.addEventListener("keydown", (event) => {
  if (event.repeat || event.ctrlKey || event.metaKey || event.altKey) return;
  const key = event.key.length === 1 ? event.key.toLowerCase() : event.key;
  if (key === "r" || key === " ") { event.preventDefault(); play(); }
  else if (KEYS[key]) { event.preventDefault(); answer(KEYS[key]); }
});
refresh();
