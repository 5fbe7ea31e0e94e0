// The timeline: a ruler of frames with the playhead (lower lane: click or drag to scrub) and the key poses
// (upper lane: click to mark or unmark, drag a key to move it to another frame; a key with `groups` keys only
// those joint groups and is drawn hollow).

const KEY_LANE = 0.5;  // the upper half of the canvas holds the keys
const GRAB_PX = 6;

export class Timeline {
  constructor(canvas, { onScrub, onToggle, onMove }) {
    Object.assign(this, { canvas, onScrub, onToggle, onMove });
    this.frames = 1;
    this.current = 0;
    this.keys = [];        // [{src, at}] key poses: taken at source frame src, placed at output frame at
    this.spans = [];       // [[first, last]] shaded ranges (stitched transitions)
    this.path = null;      // [first, last] frames a root path covers, or null
    this.editable = true;
    this.drag = null;
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.moveTo(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  set(props) {
    Object.assign(this, props);
    this.draw();
  }

  x(frame) {
    const w = this.canvas.clientWidth, pad = 10;
    return pad + (w - 2 * pad) * (this.frames > 1 ? frame / (this.frames - 1) : 0);
  }

  frameAt(clientX) {
    const rect = this.canvas.getBoundingClientRect(), pad = 10;
    const t = (clientX - rect.left - pad) / Math.max(rect.width - 2 * pad, 1);
    return Math.max(0, Math.min(this.frames - 1, Math.round(t * (this.frames - 1))));
  }

  keyNear(clientX) {
    const rect = this.canvas.getBoundingClientRect();
    return this.keys.find((k) => Math.abs(this.x(k.at) + rect.left - clientX) <= GRAB_PX);
  }

  down(e) {
    const rect = this.canvas.getBoundingClientRect();
    const inKeys = e.clientY - rect.top < rect.height * KEY_LANE;
    this.canvas.setPointerCapture(e.pointerId);
    if (inKeys && this.editable) {
      this.drag = { kind: "key", key: this.keyNear(e.clientX), frame: this.frameAt(e.clientX), moved: false };
    } else {
      this.drag = { kind: "scrub" };
      this.onScrub(this.frameAt(e.clientX));
    }
  }

  moveTo(e) {
    if (!this.drag) return;
    const frame = this.frameAt(e.clientX);
    if (this.drag.kind === "scrub") return this.onScrub(frame);
    if (this.drag.key && frame !== this.drag.key.at && !this.keys.some((k) => k.at === frame)) {
      this.drag.moved = true;
      this.onMove(this.drag.key, frame);
    }
  }

  up(e) {
    const drag = this.drag;
    this.drag = null;
    if (drag && drag.kind === "key" && !drag.moved) this.onToggle(drag.key ? drag.key.at : drag.frame);
  }

  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const lane = h * KEY_LANE;
    g.fillStyle = this.editable ? "#fff4e6" : "#f0f0f0";
    g.fillRect(0, 0, w, lane);
    g.fillStyle = "rgba(42,109,244,0.15)";
    for (const [a, b] of this.spans) g.fillRect(this.x(a), lane, Math.max(this.x(b) - this.x(a), 2), h - lane);
    const step = [1, 5, 10, 25, 50, 100, 250, 500, 1000].find((s) => (w - 20) * s / this.frames > 40) || 1000;
    g.strokeStyle = "#bbb";
    g.fillStyle = "#666";
    g.font = "10px system-ui, sans-serif";
    for (let f = 0; f < this.frames; f += step) {
      const x = this.x(f);
      g.beginPath();
      g.moveTo(x, lane);
      g.lineTo(x, h);
      g.stroke();
      g.fillText(String(f), x + 2, h - 4);
    }
    if (this.path) {  // the frames a root path covers: a green stripe under the keys
      const [a, b] = this.path;
      g.fillStyle = "#059669";
      g.fillRect(this.x(a), lane - 4, Math.max(this.x(b) - this.x(a), 2), 3);
    }
    for (const k of this.keys) {
      const x = this.x(k.at), y = lane / 2;
      g.beginPath();
      g.moveTo(x, y - 7); g.lineTo(x + 6, y); g.lineTo(x, y + 7); g.lineTo(x - 6, y);
      g.closePath();
      if (k.groups) {  // a partial key (some joint groups only): hollow
        g.fillStyle = "#fff";
        g.fill();
        g.strokeStyle = "#ff7a00";
        g.lineWidth = 2;
        g.stroke();
        g.lineWidth = 1;
      } else {
        g.fillStyle = "#ff7a00";
        g.fill();
      }
      if (k.src !== k.at) {
        g.fillStyle = "#8a4a00";
        g.fillText(`←${k.src}`, x + 7, y + 3);
      }
    }
    const x = this.x(this.current);
    g.strokeStyle = "#2a6df4";
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(x, 0);
    g.lineTo(x, h);
    g.stroke();
    g.lineWidth = 1;
  }
}
