// The joint groups of a key pose: a box per group (GET /api/joint-groups) beside the key at the playhead; a key
// keys all joints, or only the groups ticked (the rest are generated). Each change is an undo step.

import { edit, state } from "./main.js";

const $ = (id) => document.getElementById(id);

function buildGroupBoxes() {
  for (const g of state.groups) {
    const label = document.createElement("label");
    label.title = g.joints.join(", ");
    const box = Object.assign(document.createElement("input"), { type: "checkbox", value: g.name });
    box.addEventListener("change", () => setGroups(g.name, box.checked));
    label.append(box, ` ${g.name}`);
    $("group-boxes").appendChild(label);
  }
}

function showKeyJoints() {
  const key = state.mode === "stitch" ? null : state.keys.find((k) => k.at === state.frame);
  $("key-joints").hidden = !key;
  if (!key) return;
  $("key-joints-title").textContent = `the key at ${key.at} keys`;
  for (const box of $("group-boxes").querySelectorAll("input")) {
    box.checked = key.groups ? key.groups.includes(box.value) : box.value === "all";
  }
}

function setGroups(name, on) {
  const key = state.keys.find((k) => k.at === state.frame);
  if (!key) return;
  edit(`joint groups of the key at ${key.at}`, () => {
    const chosen = (key.groups || []).filter((g) => g !== name).concat(on && name !== "all" ? [name] : []);
    key.groups = (name === "all" && on) || !chosen.length ? null
      : state.groups.map((g) => g.name).filter((g) => chosen.includes(g));
  });
}

export { buildGroupBoxes, setGroups, showKeyJoints };
