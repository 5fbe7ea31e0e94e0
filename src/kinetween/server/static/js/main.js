// The editor: a shot is key poses on a timeline, each a pose of the loaded clip, a generated frame or a pose made
// by hand (posing.js), at the model's frame rate; generate in-betweens (variants, the interpolation for
// comparison), stitch two clips, download BVH or glTF at the clip's own rate. Every edit is an undo step and the
// work is kept in the browser (work.js, snapshot.js); clips are opened in clips.js, a key's joint groups set in
// groups.js, requests built and run in generate.js (the work is the server's: /static/help.html). The names of
// those modules that ui.js and generate.js use are exported from here too.

import { mirrorPose, positionsOf, standingPose } from "./bvh.js";
import { loadClip, loadPath, refreshClips, switchClip, uploadFile } from "./clips.js";
import { buildGroupBoxes, showKeyJoints } from "./groups.js";
import { Posing } from "./posing.js";
import { moveNote as rigMoveNote } from "./rig.js";
import { capture, persist, restore, restoreSaved } from "./snapshot.js";
import { Timeline } from "./timeline.js";
import { Viewer } from "./viewer.js";
import { History, load } from "./work.js";
import * as R from "./result.js";

const $ = (id) => document.getElementById(id);

const state = {
  info: null,      // GET /api/version
  clips: [],
  clip: null,      // {id, name, fps, frames, positions, skeleton (with sides, head), bvh (parsed, at the model's
                   // fps; bvh.rig: rig.js's view of the clip's rig), rig (the server's mapping), sourceFps, ...}
  useClip: true,   // false: a shot from posed keys only (the clip gives the skeleton; between keys a key is held)
  upload: null,    // {id, name, text}: the BVH text of an uploaded clip (restored to a server that lost it)
  keys: [],        // [{at, src, values, posed, groups}]: the pose `values` (a BVH frame) is a key at output frame
                   // `at`; src: the clip frame it came from (null: generated or posed by hand); posed: edited
  groups: [],      // GET /api/joint-groups: [{name, joints}]
  path: null,      // {id, name, xz}: the clip whose root path is followed
  mode: "edit",    // "edit" | "inbetween" | "stitch": what the view shows
  result: null,
  selected: 0,     // the variant downloaded and drawn solid
  frame: 0,
  playing: false,
  clipboard: null, // a copied pose (values)
};

const viewer = new Viewer($("view"));
const timeline = new Timeline($("timeline"), {
  onScrub: (f) => setFrame(f),
  onAdd: (f) => { setFrame(f); keyOnScreen(); },
  onSelect: (key) => { timeline.range = null; setFrame(key.at); },
  onMoveKeys: (frames, delta) => edit("move keys", () => {
    for (const k of state.keys) if (frames.includes(k.at)) k.at += delta;
    state.frame = Math.min(Math.max(state.frame + delta, 0), shownFrames() - 1);
  }),
  onRange: (r) => status(`frames ${r[0]}-${r[1]} selected (${seconds(r[0])}-${seconds(r[1])}): K keys them, Delete `
                         + "removes their keys, L loops them"),
});
const history = new History(capture, restore, () => {
  $("undo").disabled = !history.undos.length;
  $("redo").disabled = !history.redos.length;
  persist();
});

function status(message, isError = false) {
  $("status-text").textContent = message;
  $("status").className = isError ? "error" : "";
}

async function guarded(label, fn) {
  try {
    status(`${label}…`);
    await fn();
  } catch (err) {
    status(err.message, true);
  }
}

const fps = () => (state.mode === "stitch" ? state.result.fps : state.info.model.fps);
const seconds = (f) => `${(f / fps()).toFixed(2)} s`;

// --- the shot's poses ------------------------------------------------------------------------------------

function keyPositions(k) {
  if (!k._pos) Object.defineProperty(k, "_pos", { value: positionsOf(state.clip.bvh, k.values), writable: true });
  return k._pos;
}

function editPose(f) {
  // The shot at frame f: a key's pose, else the clip's frame, else the key before it held (the one after at first).
  const key = state.keys.find((k) => k.at === f);
  if (key) return keyPositions(key);
  if (state.useClip && f < state.clip.frames) return state.clip.positions[f];
  const before = state.keys.filter((k) => k.at < f).pop() || state.keys[0];
  return before ? keyPositions(before) : positionsOf(state.clip.bvh, restAt(0));
}

function restAt(f) {
  // The rest pose (standing, arms down) where the clip's frame f has its root, on its ground.
  const bvh = state.clip.bvh;
  return standingPose(bvh, bvh.frames[Math.min(f, bvh.frames.length - 1)]);
}

function valuesOnScreen(f = state.frame) {
  // The channel values of the pose on screen at f: a key's, a generated frame's, or the clip's.
  const key = state.keys.find((k) => k.at === f);
  if (state.mode === "inbetween") return R.values(state.result, state.selected, f);
  if (key) return key.values.slice();
  if (state.useClip && f < state.clip.frames) return state.clip.bvh.frames[f].slice();
  const before = state.keys.filter((k) => k.at < f).pop() || state.keys[0];
  return before ? before.values.slice() : restAt(0);
}

function edit(label, fn) {
  fn();
  state.keys.sort((a, b) => a.at - b.at);
  keysChanged();
  history.commit(label);
}

function keyOnScreen(frames = null) {
  // Key the pose on screen at the playhead (or at each frame of the selected range); a key there is replaced.
  if (!state.clip) return status("open a clip first", true);
  if (state.mode === "stitch") return status("a stitched result has no key poses: Back to the shot first", true);
  const list = frames || [state.frame];
  const past = list.find((f) => f >= shownFrames());
  if (past !== undefined) return status(`frame ${past} is past the end of the shot (${shownFrames()} frames)`, true);
  edit(list.length > 1 ? `key frames ${list[0]}-${list[list.length - 1]}` : `key frame ${list[0]}`, () => {
    for (const f of list) {
      const fromClip = state.mode === "edit" && state.useClip && f < state.clip.frames
        && !state.keys.some((k) => k.at === f && k.posed);
      const old = state.keys.find((k) => k.at === f);
      const values = valuesOnScreen(f);
      state.keys = state.keys.filter((k) => k.at !== f);
      state.keys.push({ at: f, src: fromClip ? (old && old.src !== null ? old.src : f) : null, values,
                        posed: !fromClip, groups: old ? old.groups : null });
    }
  });
  status(list.length > 1 ? `keyed frames ${list[0]}-${list[list.length - 1]}` : `keyed frame ${list[0]}`);
}

function deleteKeys() {
  const range = timeline.range;
  const gone = state.keys.filter((k) => timeline.selected.has(k.at) || (range && k.at >= range[0] && k.at <= range[1]));
  if (!gone.length) return status("no key selected: click a key (shift adds) or drag over frames first", true);
  edit(`delete ${gone.length} key${gone.length > 1 ? "s" : ""}`, () => {
    state.keys = state.keys.filter((k) => !gone.includes(k));
  });
  timeline.selected = new Set();
  status(`deleted the key${gone.length > 1 ? "s" : ""} at ${gone.map((k) => k.at).join(", ")} (Ctrl+Z restores)`);
}

// --- what is shown ---------------------------------------------------------------------------------------

function shownFrames() {
  if (state.mode !== "edit") return state.result.frames;
  const clipFrames = state.clip && state.useClip ? state.clip.frames : 1;
  const last = state.keys.length ? state.keys[state.keys.length - 1].at + 1 : 1;
  return Math.max(clipFrames, Number($("length").value) || 1, last);
}

function rebuildScene() {
  viewer.clear();
  if (!state.clip) return;
  if (state.mode === "edit") {
    viewer.addFigure(state.clip.skeleton, editPose, { color: 0x6b7280, frames: shownFrames() });
    viewer.setKeyGhost(state.clip.skeleton, () => null);
  } else {
    R.addFigures(viewer, state, $("layout").value, $("show-source").checked);
    viewer.setKeyGhost(state.result.skeleton, (f) => {
      const key = $("show-keys").checked && state.mode === "inbetween" && state.keys.find((k) => k.at === f);
      return key ? keyPositions(key) : null;
    });
  }
  const frames = shownFrames(), path = shownPath();
  viewer.setPath(path, 0x059669);
  timeline.set({ frames, fps: fps(), keys: state.mode === "stitch" ? [] : state.keys, editable: state.mode !== "stitch",
                 spans: state.mode === "stitch" ? state.result.transitions : [],
                 path: path ? [0, path.length - 1] : null });
  if (timeline.loop && timeline.loop[1] >= frames) timeline.loop = null;
  const modelFps = state.info.model.fps, clipFps = state.clip.sourceFps;
  $("length-s").textContent = `(${((Number($("length").value) || 0) / modelFps).toFixed(2)} s at ${modelFps} fps)`;
  const transition = Number($("transition").value) || 0;
  $("transition-s").textContent = `(${(transition / clipFps).toFixed(2)} s at ${clipFps} fps)`;
  $("back").disabled = !state.result;
  $("back").textContent = state.mode === "edit" ? "Show the result" : "Back to the shot";
  setFrame(Math.min(state.frame, frames - 1));
  posing.place();
}

function shownPath() {
  if (state.mode === "stitch") return null;
  const path = state.mode === "inbetween" ? state.result.path : state.path;
  const frames = state.mode === "inbetween" ? state.result.frames : Number($("length").value) || 1;
  return path ? path.xz.slice(0, frames) : null;
}

function setFrame(f) {
  state.frame = f;
  const key = state.mode !== "stitch" && state.keys.find((k) => k.at === f);
  viewer.show(f);
  timeline.set({ current: f });
  $("frame-label").textContent = `frame ${f} / ${shownFrames() - 1} · ${seconds(f)} / ${seconds(shownFrames() - 1)}`
    + (key ? ` (key pose${key.groups ? `: ${key.groups.join("+")}` : ""}${key.posed ? ", posed" : ""})` : "");
  showKeyJoints();
  if (!viewer.gizmo.dragging) posing.place();
}

const keyLabel = (k) => (k.posed ? `${k.at}✎` : k.src === k.at ? `${k.at}` : `${k.at}←${k.src}`)
  + (k.groups ? ` (${k.groups.join("+")})` : "");

function keysChanged() {
  state.keys.sort((a, b) => a.at - b.at);
  $("key-list").textContent = state.keys.length ? "keys at " + state.keys.map(keyLabel).join(", ") : "no key poses";
  rebuildScene();
}

// --- posing ----------------------------------------------------------------------------------------------

const posing = new Posing({
  viewer,
  rootJoint: () => state.clip.skeleton.trajectory_joint || 0,
  context: () => (state.clip && state.mode !== "stitch" ? { bvh: state.clip.bvh, values: valuesOnScreen() } : null),
  begin: () => {
    // A pose is edited on the key at the playhead: the pose on screen is keyed first when there is none, and
    // the view goes back to the shot (a generated frame becomes a posed key).
    if (state.mode !== "edit" || !state.keys.some((k) => k.at === state.frame)) {
      const values = valuesOnScreen();
      state.keys = state.keys.filter((k) => k.at !== state.frame);
      state.keys.push({ at: state.frame, src: null, values, posed: true, groups: null });
      state.mode = "edit";
      keysChanged();
    }
    return state.keys.find((k) => k.at === state.frame).values.slice();
  },
  apply: (values) => {
    const key = state.keys.find((k) => k.at === state.frame);
    key.values = values;
    key.posed = true;
    key.src = null;
    key._pos = null;
    viewer.show(state.frame);
  },
  end: () => { keysChanged(); history.commit("pose"); },
  selected: (j, mode) => {
    $("joint-select").value = String(j);
    $("joint-label").textContent = j < 0 ? "click a joint of the figure"
      : `${state.clip.skeleton.names[j]}: ${mode === "rotate" ? "rotate" : posing.isRoot(state.clip.bvh, j)
        ? "move the root" : "move (IK)"}`;
    $("mode-rotate").classList.toggle("on", mode === "rotate");
    $("mode-move").classList.toggle("on", mode === "move");
  },
});

function moveNote() {
  return rigMoveNote(state.clip.skeleton.names, posing.joint, state.clip.bvh.rig);
}

function drawnSkeleton(skeleton) {
  // A result's skeleton with the clip's sides and head, when it is the clip's rig.
  const clip = state.clip && state.clip.skeleton;
  const same = clip && skeleton.names.length === clip.names.length && skeleton.names.every((n, j) => n === clip.names[j]);
  return same ? { ...skeleton, sides: clip.sides, head: clip.head } : skeleton;
}

function jointChoices() {
  // The joint list beside the figure: every drawn joint by name (a finger is small to click).
  const sel = $("joint-select"), sk = state.clip.skeleton;
  sel.innerHTML = "";
  sel.add(new Option("pick a joint by name…", "-1"));
  sk.names.forEach((n, j) => { if (j >= (sk.trajectory_joint || 0)) sel.add(new Option(n, String(j))); });
  sel.value = String(posing.joint);
}

function poseEdit(label, fn) {
  // An edit of the whole pose at the playhead (mirror, paste, rest pose): one undo step.
  if (!state.clip || state.mode === "stitch") return status("open a clip first", true);
  const values = posing.host.begin();
  posing.host.apply(fn(values));
  posing.host.end();
  status(`${label} at frame ${state.frame}`);
}

export { state, setFrame, shownFrames, status, guarded, history, keyOnScreen, deleteKeys, poseEdit, posing,
         restAt, valuesOnScreen, rebuildScene, switchClip, uploadFile, loadClip, loadPath, refreshClips, restoreSaved,
         buildGroupBoxes, keysChanged, persist, fps, edit, mirrorPose, timeline, viewer, load, moveNote,
         drawnSkeleton, jointChoices };
