// The server's JSON API (see /docs). Every call resolves to the parsed body, or throws an Error whose message is
// the server's one-line {"error": ...} message.

async function call(method, path, body) {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const type = response.headers.get("Content-Type") || "";
  if (!response.ok) {
    let message = `${method} ${path}: HTTP ${response.status}`;
    if (type.includes("json")) message = (await response.json()).error || message;
    throw new Error(message);
  }
  if (type.includes("json")) return response.json();
  return response.blob();
}

export const api = {
  version: () => call("GET", "/api/version"),
  jointGroups: () => call("GET", "/api/joint-groups"),
  clips: () => call("GET", "/api/clips"),
  clip: (id, fps) => call("GET", `/api/clips/${encodeURIComponent(id)}?include_bvh=false` +
                                 (fps ? `&fps=${fps}` : "")),
  upload: (name, bvh) => call("POST", "/api/clips", { name, bvh }),
  inbetween: (request) => call("POST", "/api/inbetween", request),
  stitch: (request) => call("POST", "/api/stitch", request),
  convert: (request) => call("POST", "/api/convert", request),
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
