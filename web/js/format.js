// Formatting and DOM shorthands shared by every panel. Display only: data-* attributes keep
// the raw numbers the tests and other tools read.

export const $ = (sel, root = document) => root.querySelector(sel);
export const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
const MINUS = "\u2212";

/** Fixed decimals with a typographic minus. */
export function fmt(v, d = 3) {
  if (v === null || v === undefined || !Number.isFinite(v)) return "—";
  const s = Math.abs(v).toFixed(d);
  return (v < 0 && Number(s) !== 0 ? MINUS : "") + s;
}
/** Fixed decimals with an explicit sign (a figure space for zero, so columns line up). */
export function fmtS(v, d = 3) {
  if (!Number.isFinite(v)) return "—";
  const s = Math.abs(v).toFixed(d);
  return (Number(s) === 0 ? "\u2007" : v < 0 ? MINUS : "+") + s;
}
/** Significant-figure formatting for metrics of unknown scale. */
export function fmtG(v, sig = 3) {
  if (!Number.isFinite(v)) return "—";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return (v < 0 ? MINUS : "") + a.toExponential(sig - 1);
  const d = a === 0 ? sig - 1 : Math.max(0, sig - 1 - Math.floor(Math.log10(a)));
  return fmt(v, Math.min(d, 6));
}
export const pct = (w, d = 1) => (Number.isFinite(w) ? (w * 100).toFixed(d) + "\u202f%" : "—");
/** A unit after a number (thin space), or nothing. */
export const unit = (u) => (u ? "\u202f" + u : "");

const ALGO_NAMES = { protosac: "ProtoSAC", sac: "SAC", shared_pw_net: "Shared-PW-Net", mixture_imitation: "Mixture imitation" };
export const algoName = (a) => ALGO_NAMES[a] || String(a).toUpperCase();
