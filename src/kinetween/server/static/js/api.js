// The server's JSON API (/openapi.json; the page's own help at /static/help.html). Every call resolves to the
// parsed body, or throws an Error whose message is the server's one-line {"error": ...} message (and whose
// `status` is the HTTP status).

async function call(method, path, body, signal) {
  const init = { method, headers: {}, signal };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = typeof body === "string" ? body : JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const type = response.headers.get("Content-Type") || "";
  if (!response.ok) {
    let message = `${method} ${path}: HTTP ${response.status}`;
    if (type.includes("json")) message = (await response.json()).error || message;
    throw Object.assign(new Error(message), { status: response.status });
  }
  if (response.status === 204) return null;
  if (type.includes("json")) return response.json();
  return response.blob();
}

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

export const api = {
  jobs: false,  // whether the server has the job API (POST /api/jobs): found from /openapi.json at start
  version: () => call("GET", "/api/version"),
  jointGroups: () => call("GET", "/api/joint-groups"),
  clips: () => call("GET", "/api/clips"),
  clip: (id, fps, bvh = false) => call("GET", `/api/clips/${encodeURIComponent(id)}?include_bvh=${bvh}`
                                            + (fps ? `&fps=${fps}` : "")),
  upload: (body) => call("POST", "/api/clips", body),
  remove: (id) => call("DELETE", `/api/clips/${encodeURIComponent(id)}`),
  convert: (request) => call("POST", "/api/convert", request),

  async probeJobs() {
    // The job API is optional: a server without it answers the synchronous endpoints only. Asking the schema
    // (rather than trying POST /api/jobs) keeps a 404 out of the browser's console.
    try {
      const schema = await call("GET", "/openapi.json");
      this.jobs = Object.keys(schema.paths || {}).includes("/api/jobs");
    } catch {
      this.jobs = false;
    }
    return this.jobs;
  },

  async run(kind, request, { onProgress = () => {}, task = {} } = {}) {
    // `kind` ("inbetween" | "stitch") as a job when the server has the job API: queued, polled for progress
    // (onProgress({status, position, done, total})), cancelled by task.cancel(); else the synchronous endpoint
    // (task.cancel() then stops waiting for it). Resolves to the endpoint's JSON.
    const controller = new AbortController();
    if (!this.jobs) {
      task.cancel = () => controller.abort();
      onProgress({ status: "running", position: 0, done: 0, total: 0 });
      try {
        return await call("POST", `/api/${kind}`, request, controller.signal);
      } catch (err) {
        if (err.name === "AbortError") throw new Error(`${kind}: cancelled`);
        throw err;
      }
    }
    const job = await call("POST", "/api/jobs", { kind, request });
    let cancelled = false;
    task.cancel = async () => {
      cancelled = true;
      try { await call("DELETE", `/api/jobs/${job.id}`); } catch { /* done already */ }
    };
    onProgress(job);
    for (;;) {
      await sleep(150);
      const now = await call("GET", `/api/jobs/${job.id}`);
      onProgress(now);
      if (now.status === "done") return call("GET", `/api/jobs/${job.id}/result`);
      if (now.status === "failed") throw new Error(now.error || `${kind}: failed`);
      if (now.status === "cancelled" || cancelled) throw new Error(`${kind}: cancelled`);
    }
  },
};

export function download(blob, name) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}
