// The client of the server's JSON API: the bearer token (from ?token=… once, then this tab's
// sessionStorage, or the token form), error objects that keep the status, and images and SVG
// plots fetched through the same token (an <img src> could not send the header).

export const auth = {
  token: "",
  /** A 401 stops the background polling until a new token is given. */
  blocked: false,
  /** Called with the ApiError of every 401 (set by token.js). */
  onUnauthorized: null,
};

/** Reads the token and moves a ?token= out of the address bar and the history. */
export function initToken() {
  const params = new URLSearchParams(location.search);
  auth.token = params.get("token") || sessionStorage.getItem("protosac-token") || "";
  if (params.has("token")) {
    sessionStorage.setItem("protosac-token", auth.token);
    params.delete("token");
    history.replaceState(null, "", location.pathname + (params.toString() ? "?" + params : "") + location.hash);
  }
}

export function setToken(token) {
  auth.token = token;
  auth.blocked = false;
  if (token) sessionStorage.setItem("protosac-token", token); else sessionStorage.removeItem("protosac-token");
}

export class ApiError extends Error {
  constructor(status, message) { super(message); this.status = status; }
  toString() { return this.status ? `${this.status}: ${this.message}` : this.message; }
}

/** fetch with the token; the server's {"error": …} message on failure. `raw`: the Response. */
export async function api(path, opts = {}) {
  const headers = Object.assign({}, opts.headers || {});
  if (auth.token) headers["Authorization"] = "Bearer " + auth.token;
  let res;
  try {
    res = await fetch(path, { method: opts.method || "GET", body: opts.body, headers });
  } catch (e) {
    throw new ApiError(0, `cannot reach the server (${e.message})`);
  }
  if (!res.ok) {
    let msg = res.statusText || "request failed";
    try { const j = await res.json(); if (j && typeof j.error === "string") msg = j.error; } catch (_) { /* not JSON */ }
    const err = new ApiError(res.status, msg);
    if (res.status === 401 && auth.onUnauthorized) auth.onUnauthorized(err);
    throw err;
  }
  return opts.raw ? res : res.json();
}

export const enc = encodeURIComponent;
export const mpath = (id, rest = "") => `/api/models/${enc(id)}${rest}`;

let blobUrls = [];
/** Loads an image through fetch into an <img>; a failure shows in its alt text. */
export async function loadImage(img, url) {
  try {
    const res = await api(url, { raw: true });
    const u = URL.createObjectURL(await res.blob());
    blobUrls.push(u);
    img.src = u;
  } catch (e) {
    img.alt = "image failed: " + e;
    img.title = String(e);
  }
}
/** Frees the images of the previous model. */
export function releaseBlobs() { for (const u of blobUrls) URL.revokeObjectURL(u); blobUrls = []; }

/** The text of one of the server's SVG plots (the same SVG the reports embed). */
export async function fetchSvg(url) {
  const res = await api(url, { raw: true });
  const text = await res.text();
  if (!text.trimStart().startsWith("<svg")) throw new ApiError(res.status, `${url} did not return an SVG`);
  return text;
}
