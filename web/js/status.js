// The error banner, the notice line and the connection indicator in the header.

import { $ } from "./format.js";
import { ApiError } from "./api.js";

export function showError(err, context) {
  const text = (context ? context + ": " : "") + (err instanceof ApiError ? err.toString() : String((err && err.message) || err));
  $("#error-msg").textContent = text;
  $("#error").hidden = false;
}
export function clearError() { $("#error").hidden = true; $("#error-msg").textContent = ""; }
/** Clears an old error when a model loads, except a 401 (which still holds). */
export function clearErrorIfStale() { if (!$("#error").hidden && !/401/.test($("#error-msg").textContent)) clearError(); }
export function notice(text) {
  const n = $("#notice");
  n.textContent = text;
  n.hidden = !text;
}
export function setConn(ok, text) {
  const c = $("#conn");
  c.textContent = text || (ok ? "● connected" : "● offline");
  c.classList.toggle("off", !ok);
}
export function initStatus() { $("#error-close").addEventListener("click", clearError); }
