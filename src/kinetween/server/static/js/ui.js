// The editor's controls: buttons, settings, real-time playback with a loop range, keyboard shortcuts (listed in
// the help overlay, `?`), and start-up (the saved work restored).

import { api, download } from "./api.js";
import * as G from "./generate.js";
import * as M from "./main.js";
import { selectVariant } from "./result.js";

const $ = (id) => document.getElementById(id);
const { state, timeline, viewer, history, posing } = M;

// --- playback: real time at the shown motion's rate, looping over the loop range (or the whole shot) ----------

let clock = null;
function tick(now) {
  if (!state.playing) return;
  const frames = M.shownFrames();
  const [a, b] = timeline.loop || [0, frames - 1];
  const f = clock.from + Math.floor(((now - clock.t0) / 1000) * M.fps());
  const span = b - a + 1;
  const frame = f > b || f < a ? a + (((f - a) % span) + span) % span : f;
  if (frame !== state.frame) M.setFrame(frame);
  requestAnimationFrame(tick);
}

function play(on = !state.playing) {
  state.playing = on;
  $("play").textContent = on ? "❚❚" : "▶";
  if (on) {
    const [a, b] = timeline.loop || [0, M.shownFrames() - 1];
    const from = state.frame < a || state.frame > b ? a : state.frame;
    clock = { t0: performance.now(), from };
    requestAnimationFrame(tick);
  }
}

function toggleLoop() {
  if (timeline.loop) {
    timeline.set({ loop: null });
    return M.status("no loop range: playback loops over the whole shot");
  }
  const sel = [...timeline.selected];
  const r = timeline.range || (sel.length > 1 ? [Math.min(...sel), Math.max(...sel)] : null);
  if (!r) return M.status("drag over frames in the key lane first, then L loops them", true);
  timeline.set({ loop: r });
  M.status(`playback loops over frames ${r[0]}-${r[1]}`);
}

function step(d) {
  M.setFrame(Math.min(Math.max(state.frame + d, 0), M.shownFrames() - 1));
}

function jumpKey(d) {
  const keys = state.keys.map((k) => k.at);
  const next = d > 0 ? keys.find((f) => f > state.frame) : keys.filter((f) => f < state.frame).pop();
  if (next !== undefined) M.setFrame(next);
}

function keyShortcut() {
  const r = timeline.range;
  if (r) {
    const frames = [];
    for (let f = r[0]; f <= r[1]; f++) frames.push(f);
    M.keyOnScreen(frames);
  } else {
    M.keyOnScreen();
  }
}

async function undo(redo = false) {
  const label = await (redo ? history.redo() : history.undo());
  M.status(label ? `${redo ? "redid" : "undid"}: ${label}` : `nothing to ${redo ? "redo" : "undo"}`, !label);
}

function copyPose() {
  if (!state.clip || state.mode === "stitch") return;
  state.clipboard = M.valuesOnScreen();
  M.status(`copied the pose at frame ${state.frame}`);
}

function pastePose() {
  if (!state.clipboard) return M.status("copy a pose first (Ctrl+C)", true);
  const pose = state.clipboard.slice();
  M.poseEdit("pasted the pose", () => pose);
}

function mirror() {
  M.poseEdit("mirrored the pose", (values) => M.mirrorPose(state.clip.bvh, values));
}

function restPose() {
  M.poseEdit("the rest pose", (values) => {
    const rest = M.restAt(0);
    const root = state.clip.skeleton.trajectory_joint || 0;
    for (const c of state.clip.bvh.channels[root]) if (c.kind === "position") rest[c.index] = values[c.index];
    return rest;
  });
}

function newShot() {
  // A shot from posed keys only: no clip frames between keys; the rest pose keyed at frame 0.
  if (!state.clip) return;
  if (state.keys.length && !window.confirm(`Start a new shot? The ${state.keys.length} key poses of this one are `
      + "dropped (Ctrl+Z brings them back).")) return M.status("kept the shot");
  M.edit("new shot", () => {
    state.useClip = false;
    state.mode = "edit";
    state.keys = [{ at: 0, src: null, values: M.restAt(0), posed: true, groups: null }];
    state.frame = 0;
  });
  M.status("a new shot: the rest pose keyed at frame 0; pose it, key more frames (K), generate");
}

const HANDLERS = {
  " ": () => play(), k: keyShortcut, K: keyShortcut, Delete: M.deleteKeys, Backspace: M.deleteKeys,
  ArrowRight: () => step(1), ArrowLeft: () => step(-1), ".": () => jumpKey(1), ",": () => jumpKey(-1),
  Home: () => M.setFrame(0), End: () => M.setFrame(M.shownFrames() - 1),
  l: toggleLoop, L: toggleLoop, r: () => posing.setMode("rotate"), g: () => posing.setMode("move") ||
    M.status(M.moveNote(), true),
  m: mirror, o: () => { $("onion").checked = !$("onion").checked; onionChanged(); },
  v: () => selectVariant(state, state.selected + 1, M.rebuildScene),
  Escape: () => { posing.select(-1); closeHelp(); timeline.set({ range: null, selected: new Set() }); },
  "?": () => { $("help").hidden = !$("help").hidden; },
  f: () => { timeline.set({ view: null }); }, "=": () => timeline.zoom(0.8, state.frame),
  "+": () => timeline.zoom(0.8, state.frame), "-": () => timeline.zoom(1.25, state.frame),
};

function closeHelp() { $("help").hidden = true; }

function onionChanged() {
  viewer.setOnion($("onion").checked);
  history.commit("onion skin");
}

function keydown(e) {
  const typing = ["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName) && e.target.type !== "checkbox"
    && e.target.type !== "radio";
  if (typing) return;
  const ctrl = e.ctrlKey || e.metaKey;
  if (ctrl && (e.key === "z" || e.key === "Z")) { e.preventDefault(); return undo(e.shiftKey); }
  if (ctrl && e.key === "y") { e.preventDefault(); return undo(true); }
  if (ctrl && e.key === "c") return copyPose();
  if (ctrl && e.key === "v") return pastePose();
  if (ctrl) return;
  const handler = HANDLERS[e.key];
  if (handler) {
    e.preventDefault();
    handler();
  }
}

function wire() {
  $("clip-select").addEventListener("change", (e) => M.guarded("loading", () => M.switchClip(e.target.value)));
  $("file-input").addEventListener("change", (e) => M.guarded("uploading", async () => {
    const file = e.target.files[0];
    e.target.value = "";
    if (file) await M.uploadFile(file);
  }));
  const click = (id, fn) => $(id).addEventListener("click", fn);
  click("toggle-key", keyShortcut);
  click("delete-keys", M.deleteKeys);
  click("clear-keys", () => {
    if (!state.keys.length) return;
    const n = state.keys.length;
    M.edit("clear keys", () => { state.keys = []; });
    M.status(`cleared ${n} keys (Ctrl+Z restores them)`);
  });
  click("new-shot", newShot);
  click("mode-rotate", () => posing.setMode("rotate"));
  click("mode-move", () => posing.setMode("move") || M.status(M.moveNote(), true));
  $("joint-select").addEventListener("change", (e) => {
    posing.select(Number(e.target.value));
    e.target.blur();  // the keyboard shortcuts (R, G) go to the page again
  });
  click("mirror", mirror);
  click("copy-pose", copyPose);
  click("paste-pose", pastePose);
  click("rest-pose", restPose);
  click("undo", () => undo(false));
  click("redo", () => undo(true));
  click("help-button", () => { $("help").hidden = !$("help").hidden; });
  click("help-close", closeHelp);
  click("generate", () => M.guarded("generating", G.generate));
  click("variant", () => {
    $("seed").value = (Number($("seed").value) || 0) + 1;
    history.commit("seed");
    M.guarded("generating", G.generate);
  });
  click("stitch", () => M.guarded("stitching", G.stitch));
  click("cancel", async () => {
    $("cancel").disabled = true;
    M.status("cancelling…");
    if (G.task && G.task.cancel) await G.task.cancel();
  });
  click("play", () => play());
  click("loop", toggleLoop);
  $("follow").addEventListener("change", (e) => { viewer.follow = e.target.checked; viewer.lastRoot = null; });
  for (const id of ["show-keys", "show-source"]) $(id).addEventListener("change", () => M.rebuildScene());
  $("onion").addEventListener("change", onionChanged);
  $("layout").addEventListener("change", () => { M.rebuildScene(); history.commit("variant layout"); });
  $("path-select").addEventListener("change", (e) => M.guarded("loading the path", async () => {
    await M.loadPath(e.target.value);
    history.commit("root path");
  }));
  for (const id of ["length", "samples", "seed", "sampler", "steps", "noise-scale", "fix-feet", "interp",
                    "path-facing", "transition", "stitch-select", "download-fps"]) {
    $(id).addEventListener("change", () => {
      if (id === "length" || id === "transition") M.rebuildScene();
      history.commit(`setting ${id}`);
    });
  }
  click("back", () => {
    state.mode = state.mode === "edit" && state.result ? state.result.kind : "edit";
    M.rebuildScene();
    M.persist();
  });
  click("download-bvh", () => M.guarded("preparing the BVH", async () => {
    const { bvh, name } = await G.resultBVH();
    download(new Blob([bvh], { type: "text/plain" }), `${name}.bvh`);
    M.status(`downloaded ${name}.bvh at ${$("download-fps").value || state.result.fps} fps`);
  }));
  click("download-glb", () => M.guarded("converting", async () => {
    const { bvh, name } = await G.resultBVH();
    download(await api.convert({ motion: bvh, format: "glb", name }), `${name}.glb`);
    M.status(`downloaded ${name}.glb`);
  }));
  click("export-jobs", () => M.guarded("exporting", async () => G.exportJobs()));
  document.addEventListener("keydown", keydown);
}

async function start() {
  state.info = await api.version();
  const m = state.info.model;
  $("model-info").textContent = `model ${m.checkpoint}, ${(m.parameters / 1e6).toFixed(2)} M parameters, `
    + `${m.skeleton.names.length} joints, ${m.fps} fps, window ${m.window}`;
  for (const s of state.info.samplers) $("sampler").add(new Option(s, s));
  $("sampler").value = state.info.defaults.sampler;
  $("steps").value = state.info.defaults.num_inference_steps;
  $("noise-scale").value = state.info.defaults.noise_scale;
  state.groups = (await api.jointGroups()).groups;
  M.buildGroupBoxes();
  await api.probeJobs();
  wire();
  await M.refreshClips();
  const saved = M.load();
  let restored = false;
  if (saved && saved.doc) {
    try {
      await M.restoreSaved(saved);
      restored = true;
    } catch (err) {
      M.status(`could not restore the saved shot: ${err.message}`, true);
    }
  }
  if (!restored) {
    const first = state.clips.find((c) => c.matches_model);
    if (first) await M.loadClip(first.id);
  }
  history.reset();
  window.kinetweenEditor.ready = true;
}

window.kinetweenEditor = { state, ready: false, setFrame: M.setFrame, timeline, viewer, history, posing,
                           keyOnScreen: M.keyOnScreen };
M.guarded("starting", start);
