// HTTP client for the ExoStride API: same-origin, cookie-authenticated, JSON in and out.

/**
 * An API failure with the server's message, for 422s a field → message map, and the parsed body
 * (extra fields such as a 409's `running_session_id`, see {@link errorField}).
 */
export class ApiError extends Error {
  constructor(status, message, fieldErrors = {}, body = null) {
    super(message);
    this.status = status;
    this.fieldErrors = fieldErrors;
    this.body = body;
  }
}

/** A named field of an error body, at its top level or inside an object `detail`; null when absent. */
export function errorField(err, name) {
  const body = err && err.body;
  if (!body || typeof body !== "object") return null;
  if (body[name] !== undefined) return body[name];
  const detail = body.detail;
  return detail && typeof detail === "object" && !Array.isArray(detail) && detail[name] !== undefined ? detail[name] : null;
}

/** Field errors from FastAPI-style details: `[{loc: ["body", "body_mass_kg"], msg}]`. */
export function fieldErrorsFrom(detail) {
  const errors = {};
  if (!Array.isArray(detail)) return errors;
  for (const item of detail) {
    const loc = Array.isArray(item.loc) ? item.loc : [];
    const field = loc.length ? String(loc[loc.length - 1]) : "body";
    const msg = String(item.msg || item.message || "invalid value").replace(/^Value error, /, "");
    errors[field] = errors[field] ? `${errors[field]}; ${msg}` : msg;
  }
  return errors;
}

function messageFrom(status, body) {
  if (body && typeof body.detail === "string") return body.detail;
  if (body && body.detail && typeof body.detail === "object" && !Array.isArray(body.detail)) {
    const inner = body.detail.detail ?? body.detail.message;
    if (typeof inner === "string") return inner;
  }
  if (body && typeof body.message === "string") return body.message;
  if (body && Array.isArray(body.detail)) {
    return body.detail.map((d) => `${(d.loc || []).slice(1).join(".") || "request"}: ${d.msg}`).join("; ");
  }
  return `Request failed (HTTP ${status})`;
}

let unauthorizedHandler = () => {};

/** Registers what happens when the session cookie has expired (the app shows sign-in). */
export function onUnauthorized(handler) {
  unauthorizedHandler = handler;
}

/** Calls the API; resolves to the parsed JSON (or null for 204), rejects with ApiError. */
export async function api(method, path, body) {
  const init = { method, credentials: "same-origin", headers: { Accept: "application/json" } };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, "Server unreachable: check the network connection to the ExoStride server.");
  }
  const text = await response.text();
  let parsed = null;
  if (text) {
    try { parsed = JSON.parse(text); } catch { parsed = { detail: text }; }
  }
  if (!response.ok) {
    if (response.status === 401 && !path.startsWith("/api/auth/")) unauthorizedHandler();
    const detail = parsed && parsed.detail;
    throw new ApiError(response.status, messageFrom(response.status, parsed), fieldErrorsFrom(detail), parsed);
  }
  return parsed;
}

export const get = (path) => api("GET", path);
export const post = (path, body) => api("POST", path, body ?? {});
export const put = (path, body) => api("PUT", path, body);
export const patch = (path, body) => api("PATCH", path, body);
export const del = (path) => api("DELETE", path);
