// The 3D view: figures (figure.js) over a ground grid, an orbit camera that can follow the figure, onion-skin
// ghosts of the neighbouring frames, the key pose's ghost at a key, and a posing gizmo (three.js
// TransformControls) on a picked joint. Positions are (joints, 3) arrays in the file's units and axes: figures, ghosts
// and the gizmo's handle live in a group turned so that the rig's up axis (Y, or Z for a Z-up file: setUp) is up on
// screen, and the ground grid, the camera and a root path are in that upright view.

import * as THREE from "three";
import { OrbitControls } from "/static/vendor/three/OrbitControls.js";
import { TransformControls } from "/static/vendor/three/TransformControls.js";
import { Figure } from "./figure.js";

const ONION = [-6, -3, 3, 6];  // frames of the onion-skin ghosts around the current one

function groundGrid(cell, cells, y) {
  // A grid of cells x cells squares on the ground plane, drawn one square side per segment: long lines that pass
  // behind the camera are clipped badly by some WebGL implementations (SwiftShader), short ones are not.
  const half = (cell * cells) / 2, points = [];
  for (let i = 0; i <= cells; i++) {
    for (let k = 0; k < cells; k++) {
      const a = -half + i * cell, b = -half + k * cell;
      points.push(a, y, b, a, y, b + cell, b, y, a, b + cell, y, a);
    }
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.Float32BufferAttribute(points, 3));
  return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0xb0b0b0 }));
}

function softwareGL() {
  // Software WebGL (SwiftShader: a browser without a GPU) draws multisampled frames at half the speed.
  try {
    const gl = document.createElement("canvas").getContext("webgl2");
    const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : "";
    if (gl) gl.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|software/i.test(name);
  } catch {
    return false;
  }
}

export class Viewer {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: !softwareGL(), preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xeef0f3);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8a80, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(1, 2, 1.5);
    this.scene.add(sun);
    this.camera = new THREE.PerspectiveCamera(45, 1, 1, 100000);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    this.controls.addEventListener("change", () => this.render());
    this.gizmo = new TransformControls(this.camera, this.renderer.domElement);
    this.gizmo.addEventListener("dragging-changed", (e) => { this.controls.enabled = !e.value; });
    this.gizmo.addEventListener("change", () => this.render());
    this.world = new THREE.Group();  // the file's axes: turned so that the rig's up is up on screen (setUp)
    this.handle = new THREE.Object3D();  // what the gizmo moves: placed on the picked joint (in the file's axes)
    this.world.add(this.handle);
    this.scene.add(this.world, this.gizmo.getHelper());
    this.grid = null;
    this.entries = [];  // [{figure, pose: (frame) => positions}] drawn at the current frame; the first leads
    this.onion = [];    // ghosts of the lead at ONION frames around the current one
    this.keyGhost = null;
    this.path = null;   // the root path on the ground (setPath)
    this.ground = 0;
    this.height = 170;
    this.follow = true;
    this.onionOn = false;
    this.lastRoot = null;
    this.frame = 0;
    this.resize();
    new ResizeObserver(() => this.resize()).observe(container);
  }

  resize() {
    const w = Math.max(this.container.clientWidth, 1), h = Math.max(this.container.clientHeight, 1);
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  setUp(up) {
    // The file's up axis ([x, y, z], a unit vector) shown up on screen.
    this.world.quaternion.setFromUnitVectors(new THREE.Vector3(...up).normalize(), new THREE.Vector3(0, 1, 0));
    this.world.updateMatrixWorld(true);
  }

  fromUpright(v) {
    // A direction as shown -> in the file's axes.
    return new THREE.Vector3(...v).applyQuaternion(this.world.quaternion.clone().invert());
  }

  upright(p) {
    // A point in the file's axes as shown (the world group's turn; figure offsets are in the file's axes too).
    return new THREE.Vector3(...p).applyQuaternion(this.world.quaternion);
  }

  frameScene(positions, skeleton) {
    // Grid and camera sized to the figure: its height at the first frame, whatever the file's units and up axis.
    this.lead = skeleton.trajectory_joint || 0;
    const shown = positions.map((f) => f.slice(this.lead).map((p) => this.upright(p).toArray()));
    const pose = shown[0];
    const ys = pose.map((p) => p[1]);
    const height = Math.max(Math.max(...ys) - Math.min(...ys), 1e-3);
    this.height = height;
    const ground = Math.min(...shown.flatMap((f) => f.map((p) => p[1])));
    this.ground = ground + height / 500;  // a root path is drawn just above the grid
    if (this.grid) { this.scene.remove(this.grid); this.grid.geometry.dispose(); }
    this.grid = groundGrid(height / 2, 40, ground);
    this.scene.add(this.grid);
    this.camera.near = height / 100;
    this.camera.far = height * 200;
    this.camera.updateProjectionMatrix();
    const root = new THREE.Vector3(...pose[0]);
    this.controls.target.copy(root);
    this.camera.position.copy(root).add(new THREE.Vector3(height * 1.0, height * 0.4, height * 1.8));
    this.lastRoot = root.clone();
    this.controls.update();
  }

  setPath(xz, color = 0x059669) {
    // A root path ([[x, z], ...], one point per frame) as a line with a dot per frame on the ground; null: none.
    if (this.path) {
      this.scene.remove(this.path);
      this.path.children.forEach((c) => { c.geometry.dispose(); c.material.dispose(); });
      this.path = null;
    }
    if (xz && xz.length) {
      const points = new Float32Array(xz.flatMap(([x, z]) => [x, this.ground, z]));
      const geometry = () => new THREE.BufferGeometry().setAttribute("position", new THREE.BufferAttribute(points, 3));
      this.path = new THREE.Group();
      this.path.add(new THREE.Line(geometry(), new THREE.LineBasicMaterial({ color })),
                    new THREE.Points(geometry(), new THREE.PointsMaterial({ color, size: 4, sizeAttenuation: false })));
      this.scene.add(this.path);
    }
    this.render();
  }

  clear() {
    const all = [...this.entries.map((x) => x.figure), ...this.onion.map((x) => x.figure)];
    if (this.keyGhost) all.push(this.keyGhost);
    for (const f of all) {
      this.world.remove(f.group);
      f.dispose();
    }
    this.entries = [];
    this.onion = [];
    this.keyGhost = null;
    this.keyPose = null;
  }

  addFigure(skeleton, pose, { color, opacity = 1, sided = true, offset = null, frames = Infinity }) {
    // pose: (frame) => positions; frames: how many it has (held at its last frame past the end).
    const figure = new Figure(skeleton, { size: this.height, color, opacity, sided });
    if (offset) figure.offset.copy(offset);
    this.world.add(figure.group);
    this.entries.push({ figure, pose, frames, skeleton });
    if (this.entries.length === 1) this.setOnion(this.onionOn);
    return figure;
  }

  setKeyGhost(skeleton, keyPose, color = 0xff7a00) {
    // keyPose: (frame) => the key's positions at a key frame, else null: its ghost is drawn at the key only.
    this.keyGhost = new Figure(skeleton, { size: this.height, color, opacity: 0.3, sided: false });
    this.keyGhost.group.visible = false;
    this.world.add(this.keyGhost.group);
    this.keyPose = keyPose;
  }

  setOnion(on) {
    this.onionOn = on;
    for (const o of this.onion) { this.world.remove(o.figure.group); o.figure.dispose(); }
    this.onion = [];
    const lead = this.entries[0];
    if (on && lead) {
      for (const d of ONION) {
        const figure = new Figure(lead.skeleton, { size: this.height, color: d < 0 ? 0x7c3aed : 0x059669,
                                                   opacity: 0.16 + 0.1 * (6 - Math.abs(d)) / 3, sided: false });
        figure.offset.copy(lead.figure.offset);
        this.world.add(figure.group);
        this.onion.push({ figure, d });
      }
    }
    this.show(this.frame);
  }

  show(frame) {
    // Each figure at `frame` (held at its last frame past its end); the lead figure leads the follow camera.
    this.frame = frame;
    for (const { figure, pose, frames } of this.entries) figure.setPose(pose(Math.min(frame, frames - 1)));
    const lead = this.entries[0];
    for (const { figure, d } of this.onion) {
      const f = frame + d;
      figure.group.visible = !!lead && f >= 0 && f < lead.frames;
      if (figure.group.visible) figure.setPose(lead.pose(f));
    }
    if (this.keyGhost) {
      const pose = this.keyPose(frame);
      this.keyGhost.group.visible = !!pose;
      if (pose) {
        this.keyGhost.offset.copy(lead ? lead.figure.offset : new THREE.Vector3());
        this.keyGhost.setPose(pose);
      }
    }
    if (this.follow && lead && !this.gizmo.dragging) {
      const p = lead.pose(Math.min(frame, lead.frames - 1))[this.lead || 0];
      const root = this.upright(new THREE.Vector3(...p).add(lead.figure.offset).toArray());
      if (this.lastRoot) {
        const delta = root.clone().sub(this.lastRoot);
        this.camera.position.add(delta);
        this.controls.target.add(delta);
      }
      this.lastRoot = root;
      this.controls.update();
    }
    this.render();
  }

  // --- posing ----------------------------------------------------------------------------------------------

  pick(clientX, clientY) {
    // The joint of the lead figure under the pointer, or -1.
    const lead = this.entries[0];
    if (!lead) return -1;
    const rect = this.renderer.domElement.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1,
                                  -((clientY - rect.top) / rect.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    // a joint's ball (or the head) before a bone: a click on a joint picks it even where a bone is in front
    const [balls, bones] = lead.figure.pickables();
    const hit = ray.intersectObjects(balls, false)[0] || ray.intersectObjects(bones, false)[0];
    return hit ? lead.figure.jointOf(hit) : -1;
  }

  screenOf(joint) {
    // Page coordinates of a joint of the lead figure (for tests and the selection label).
    const lead = this.entries[0];
    const p = lead.figure.positions[joint].clone().applyMatrix4(this.world.matrixWorld).project(this.camera);
    const rect = this.renderer.domElement.getBoundingClientRect();
    return [rect.left + (p.x + 1) / 2 * rect.width, rect.top + (1 - p.y) / 2 * rect.height];
  }

  attachGizmo(position, quaternion, mode) {
    // The gizmo on a joint: "rotate" (a world rotation) or "translate" (the root, or an IK handle).
    this.handle.position.set(...position).add(this.entries[0] ? this.entries[0].figure.offset : new THREE.Vector3());
    this.handle.quaternion.copy(quaternion);
    this.gizmo.setMode(mode);
    this.gizmo.setSpace(mode === "rotate" ? "local" : "world");
    this.gizmo.setSize(0.8);
    this.gizmo.attach(this.handle);
    this.render();
  }

  detachGizmo() {
    this.gizmo.detach();
    this.render();
  }

  handleWorld() {
    // The gizmo's handle without the lead figure's display offset: [position, quaternion].
    const offset = this.entries[0] ? this.entries[0].figure.offset : new THREE.Vector3();
    const p = this.handle.position.clone().sub(offset);
    return [[p.x, p.y, p.z], this.handle.quaternion.clone()];
  }

  render() {
    // One frame drawn per animation frame however many changes asked for it (software WebGL is slow).
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.renderer.render(this.scene, this.camera);
    });
  }
}
