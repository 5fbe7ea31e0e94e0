// Posing on the figure: click a joint to select it (a click on a bone selects the joint that turns it), then
// turn it with the rotate gizmo, or with the move gizmo drag the root (moves the whole figure) or a hand or a
// foot (two-bone IK: the limb follows, the end keeps its world rotation). Every gesture edits the key at the
// playhead (made from the pose on screen if there is none) and is one undo step.

import { forward, limbOf, solveTwoBone, withWorldPosition, withWorldRotation } from "./bvh.js";

export class Posing {
  // host: {viewer, context() -> {bvh, values} of the pose on screen or null, begin() -> the key's values (keys
  // the pose on screen first when needed), apply(values) (live), end() (one undo step), selected(j, mode)}
  constructor(host) {
    this.host = host;
    this.viewer = host.viewer;
    this.joint = -1;
    this.mode = "rotate";
    this.start = null;
    const canvas = this.viewer.renderer.domElement;
    let down = null;
    canvas.addEventListener("pointerdown", (e) => { down = [e.clientX, e.clientY]; });
    canvas.addEventListener("pointerup", (e) => {
      if (!down || this.viewer.gizmo.dragging || this.dragged) { this.dragged = false; return; }
      const moved = Math.hypot(e.clientX - down[0], e.clientY - down[1]);
      down = null;
      if (moved < 4) this.select(this.viewer.pick(e.clientX, e.clientY));
    });
    const gizmo = this.viewer.gizmo;
    gizmo.addEventListener("mouseDown", () => {
      this.dragged = true;
      this.start = this.host.begin();
    });
    gizmo.addEventListener("objectChange", () => {
      if (!this.start || !gizmo.dragging) return;
      const ctx = this.host.context();
      const [position, quaternion] = this.viewer.handleWorld();
      let values;
      if (this.mode === "rotate") values = withWorldRotation(ctx.bvh, this.start, this.joint, quaternion);
      else if (this.isRoot(ctx.bvh, this.joint)) values = withWorldPosition(ctx.bvh, this.start, this.joint, position);
      else values = solveTwoBone(ctx.bvh, this.start, this.joint, position);
      this.host.apply(values);
    });
    gizmo.addEventListener("mouseUp", () => {
      if (!this.start) return;
      this.start = null;
      this.host.end();
      this.place();
    });
  }

  isRoot(bvh, j) {
    return bvh.channels[j].some((c) => c.kind === "position") && j === this.host.rootJoint();
  }

  canMove(j) {
    const ctx = this.host.context();
    return !!ctx && j >= 0 && (this.isRoot(ctx.bvh, j) || !!limbOf(ctx.bvh, j));
  }

  select(j) {
    this.joint = j;
    if (j >= 0 && this.mode === "move" && !this.canMove(j)) this.mode = "rotate";
    this.place();
  }

  setMode(mode) {
    if (mode === "move" && this.joint >= 0 && !this.canMove(this.joint)) return false;
    this.mode = mode;
    this.place();
    return true;
  }

  place() {
    // The gizmo on the selected joint of the pose on screen (none when nothing is selected or posable).
    const ctx = this.host.context();
    const lead = this.viewer.entries[0];
    if (lead) lead.figure.select(ctx ? this.joint : -1);
    if (!ctx || this.joint < 0) {
      this.viewer.detachGizmo();
      this.host.selected(-1, this.mode);
      return;
    }
    const fk = forward(ctx.bvh, ctx.values);
    this.viewer.attachGizmo(fk.positions[this.joint], fk.rotations[this.joint],
                            this.mode === "rotate" ? "rotate" : "translate");
    this.host.selected(this.joint, this.mode);
  }
}
