// The shot as a document: what an undo step captures and restores (the clip, its keys with their poses, the
// settings), saving it in the browser after every change, and restoring the last visit's work on start-up (its clip
// uploaded again when the server no longer has it, and its result).

import { api } from "./api.js";
import { loadClip, loadPath, refreshClips } from "./clips.js";
import { keysChanged, rebuildScene, state, status, viewer } from "./main.js";
import * as R from "./result.js";
import { save } from "./work.js";

const $ = (id) => document.getElementById(id);
const SETTINGS = ["length", "samples", "seed", "sampler", "steps", "noise-scale", "fix-feet", "interp", "path-facing",
                  "transition", "stitch-select", "download-fps", "layout", "onion"];

function settings() {
  return Object.fromEntries(SETTINGS.map((id) => [id, $(id).type === "checkbox" ? $(id).checked : $(id).value]));
}

function capture() {
  return { clip: state.clip ? state.clip.id : null, useClip: state.useClip, path: state.path ? state.path.id : "",
           keys: state.keys.map(({ at, src, values, posed, groups }) => ({ at, src, values, posed, groups })),
           settings: settings() };
}

async function restore(doc) {
  if (doc.clip && (!state.clip || state.clip.id !== doc.clip)) await loadClip(doc.clip);
  for (const [id, v] of Object.entries(doc.settings || {})) {
    if (!$(id)) continue;
    if ($(id).type === "checkbox") $(id).checked = v;
    else if (id !== "download-fps" || [...$(id).options].some((o) => o.value === v)) $(id).value = v;
  }
  viewer.setOnion($("onion").checked);
  state.useClip = doc.useClip !== false;
  state.keys = doc.keys.map((k) => ({ ...k }));
  if ((doc.path || "") !== (state.path ? state.path.id : "")) {
    $("path-select").value = doc.path || "";
    await loadPath(doc.path || "");
  }
  if (state.mode !== "edit" && !state.result) state.mode = "edit";
  keysChanged();
}

function persist() {
  if (!state.clip) return;
  const ok = save({ doc: capture(), frame: state.frame, upload: state.upload, mode: state.mode,
                    selected: state.selected, result: state.result });
  $("saved").textContent = ok ? "saved" : "saved (the result is too large to keep)";
}

async function restoreSaved(saved) {
  // The work of the last visit: its clip (uploaded again when the server no longer has it), keys and result.
  const doc = saved.doc;
  if (doc.clip && !state.clips.some((c) => c.id === doc.clip)) {
    if (!saved.upload || !saved.upload.text) {
      throw new Error(`the saved shot's clip ${doc.clip} is gone from the server`);
    }
    const clip = await api.upload({ name: saved.upload.name, bvh: saved.upload.text });
    state.upload = { ...saved.upload, id: clip.id };
    await refreshClips(clip.id);
    doc.clip = clip.id;
  } else if (saved.upload) {
    state.upload = saved.upload;
  }
  await restore(doc);
  if (saved.result) {
    R.show(state, saved.result, { silent: true });
    state.mode = saved.mode === "edit" ? "edit" : saved.result.kind;
    state.selected = Math.min(saved.selected || 0, saved.result.motions.length - 1);
    R.variantButtons(state, rebuildScene);
    $("back").disabled = false;
  }
  state.frame = saved.frame || 0;
  rebuildScene();
  status(`restored the saved shot: ${state.keys.length} key pose${state.keys.length === 1 ? "" : "s"} on `
         + `${state.clip.name}${saved.result ? ", with its result" : ""}`);
}

export { capture, persist, restore, restoreSaved, settings };
