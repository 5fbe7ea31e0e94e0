// A figure you can read: bones as solid rods with round joints, a head, the left side blue and the right side
// orange (centre joints in the figure's own colour); joints are pickable (userData.joint on every mesh). Any rig:
// the sides and the head come with the skeleton (rig.js, from the server's mapping) or from the joint names, and
// small joints (fingers) are drawn smaller, so that a hand's joints stay apart.

import * as THREE from "three";
import { sideOfName } from "./rig.js";

export const LEFT = 0x2a6df4, RIGHT = 0xf07a1a;
const UP = new THREE.Vector3(0, 1, 0);
const rod = new THREE.CylinderGeometry(1, 1, 1, 10, 1);
const ball = new THREE.SphereGeometry(1, 12, 8);


export class Figure {
  // skeleton: {names, parents, trajectory_joint, sides?, head?} (sides: "left" / "right" / "centre" per joint;
  // head: the head joint's index); size: the figure's height (radii follow it); color: the centre
  // colour; sided: left/right colours; opacity < 1: a ghost. Three draw calls a figure (instanced joints and
  // bones, the head): software WebGL pays for every draw call.
  constructor(skeleton, { size, color, opacity = 1, sided = true }) {
    this.parents = skeleton.parents;
    this.names = skeleton.names || this.parents.map((_, j) => `joint ${j}`);
    this.sides = skeleton.sides || this.names.map(sideOfName);
    this.first = skeleton.trajectory_joint || 0;
    this.joints = this.parents.map((_, j) => j).filter((j) => j >= this.first);
    this.bones = this.joints.filter((j) => this.parents[j] >= this.first)
      .map((j) => ({ joint: this.parents[j], child: j }));
    this.group = new THREE.Group();
    this.offset = new THREE.Vector3();
    const transparent = opacity < 1;
    this.material = new THREE.MeshLambertMaterial({ color: 0xffffff, transparent, opacity, depthWrite: !transparent });
    this.colors = { centre: new THREE.Color(color), left: new THREE.Color(sided ? LEFT : color),
                    right: new THREE.Color(sided ? RIGHT : color), selected: new THREE.Color(0xffd400) };
    this.radius = size / 55;
    this.ballMesh = new THREE.InstancedMesh(ball, this.material, this.joints.length);
    this.rodMesh = new THREE.InstancedMesh(rod, this.material, Math.max(this.bones.length, 1));
    for (const m of [this.ballMesh, this.rodMesh]) {
      m.frustumCulled = false;
      this.group.add(m);
    }
    this.positions = [];  // world position of each joint as drawn (offset included)
    this.headJoint = skeleton.head ?? this.names.findIndex((n) => /^head$/i.test(n));
    if (this.headJoint < 0) this.headJoint = this.names.findIndex((n) => /head/i.test(n));
    this.radii = null;  // each joint's ball radius, set from the first pose's bone lengths
    if (this.headJoint >= this.first) {
      this.headMaterial = new THREE.MeshLambertMaterial({ color, transparent, opacity, depthWrite: !transparent });
      this.head = new THREE.Mesh(ball, this.headMaterial);
      this.head.scale.set(size * 0.055, size * 0.068, size * 0.055);
      this.head.userData.joint = this.headJoint;
      this.head.frustumCulled = false;
      this.group.add(this.head);
    }
    this.select(-1);
  }

  jointRadii(pose) {
    // A joint's ball at most 0.4 of its own bone and 0.6 of its shortest child bone (fingers, toes), else the
    // figure's size; a bone's rod at most a quarter of its length.
    const len = (a, b) => Math.hypot(pose[a][0] - pose[b][0], pose[a][1] - pose[b][1], pose[a][2] - pose[b][2]);
    const r = this.parents.map(() => this.radius * 1.35);
    for (const { joint, child } of this.bones) {
      const l = len(joint, child);
      if (l < this.radius * 0.2) continue;  // a joint on its parent (a zero-length bone): not a size
      r[child] = Math.min(r[child], 0.4 * l);
      r[joint] = Math.min(r[joint], 0.6 * l);
    }
    return r;
  }

  setPose(pose) {
    const v = (j) => new THREE.Vector3(...pose[j]).add(this.offset);
    const m = new THREE.Matrix4(), q = new THREE.Quaternion(), s = new THREE.Vector3();
    if (!this.radii) this.radii = this.jointRadii(pose);
    this.joints.forEach((j, i) => {
      this.positions[j] = v(j);
      m.compose(this.positions[j], q.identity(), s.setScalar(this.radii[j]));
      this.ballMesh.setMatrixAt(i, m);
    });
    this.bones.forEach(({ joint, child }, i) => {
      const a = this.positions[joint], b = this.positions[child], d = b.clone().sub(a), len = d.length();
      if (len < this.radius * 0.2) {
        m.makeScale(0, 0, 0);
      } else {
        q.setFromUnitVectors(UP, d.divideScalar(len));
        const r = Math.min(this.radius, 0.25 * len);
        m.compose(a.clone().add(b).multiplyScalar(0.5), q, s.set(r, len, r));
      }
      this.rodMesh.setMatrixAt(i, m);
    });
    for (const mesh of [this.ballMesh, this.rodMesh]) {
      mesh.instanceMatrix.needsUpdate = true;
      mesh.boundingSphere = null;  // recomputed when a raycast needs it (a stale one misses the moved figure)
      mesh.boundingBox = null;
    }
    if (this.head) {
      const h = this.positions[this.headJoint], p = this.parents[this.headJoint];
      const up = p >= this.first ? h.clone().sub(this.positions[p]) : UP.clone();
      if (up.lengthSq() < 1e-12) up.copy(UP);
      up.normalize();
      this.head.position.copy(h).add(up.clone().multiplyScalar(this.head.scale.y * 0.9));
      this.head.quaternion.setFromUnitVectors(UP, up);
    }
  }

  select(j) {
    // Joint j drawn in yellow (its ball and the bones it turns); -1: none.
    this.selected = j;
    const color = (k) => (k === j ? this.colors.selected : this.colors[this.sides[k]]);
    this.joints.forEach((k, i) => this.ballMesh.setColorAt(i, color(k)));
    this.bones.forEach(({ joint, child }, i) => this.rodMesh.setColorAt(
      i, joint === j ? this.colors.selected : this.colors[this.sides[child]]));
    this.ballMesh.instanceColor.needsUpdate = true;
    this.rodMesh.instanceColor.needsUpdate = true;
  }

  setColor(color) {
    this.colors.centre.set(color);
    this.select(this.selected);
  }

  pickables() {
    // [joints and head, bones]
    return [[this.ballMesh, ...(this.head ? [this.head] : [])], [this.rodMesh]];
  }

  jointOf(hit) {
    // The joint a raycast hit picks: a ball its joint, a bone the joint that turns it, the head the head joint.
    if (hit.object === this.ballMesh) return this.joints[hit.instanceId];
    if (hit.object === this.rodMesh) return this.bones[hit.instanceId].joint;
    return hit.object.userData.joint;
  }

  dispose() {
    this.material.dispose();
    if (this.headMaterial) this.headMaterial.dispose();
    this.ballMesh.dispose();
    this.rodMesh.dispose();
  }
}
