// The explorer's helper above the per-dimension sliders, built from the server's env_metadata:
// one angle control (with a dial) for an angle the observation holds as (cos θ, sin θ), and
// the env's preset states. Nothing here knows an env by name.

import { $, esc, fmtG } from "./format.js";

let angle = null; // env_metadata.angle of the model shown, when the helper has an angle control

/** Builds the helper into `box`; `on.angle(deg, src)`, `on.dim(i, v, src)`, `on.preset(obs)`. */
export function buildHelper(box, env, bounds, on) {
  angle = env.angle && bounds.length > Math.max(env.angle.cos, env.angle.sin, env.angle.rate ?? 0) ? env.angle : null;
  const presets = env.presets.filter((p) => p.observation.length === bounds.length);
  if (!angle && !presets.length) { box.innerHTML = ""; return; }
  let controls = "";
  if (angle) {
    const r = angle.rate, rb = r === null ? null : bounds[r], ri = r === null ? null : env.observation[r];
    controls = `<div class="dims">
        <label class="lbl" for="theta-input">angle ${esc(angle.name)} <span class="hint">[°]</span><span class="b">${esc(angle.convention)}</span></label>
        <input type="range" id="theta-slider" data-testid="theta-slider" min="-180" max="180" step="0.5" aria-label="${esc(angle.name)} slider">
        <input type="number" id="theta-input" data-testid="theta-input" step="any" min="-180" max="180">
        ${rb ? `<label class="lbl" for="thetadot-input">rate ${esc(ri.name)}${ri.unit ? ` <span class="hint">[${esc(ri.unit)}]</span>` : ""}<span class="b num">∈ [${fmtG(rb.lo)}, ${fmtG(rb.hi)}]</span></label>
        <input type="range" id="thetadot-slider" data-testid="thetadot-slider" min="${rb.lo}" max="${rb.hi}" step="${(rb.hi - rb.lo) / 1000}" aria-label="${esc(ri.name)} slider">
        <input type="number" id="thetadot-input" data-testid="thetadot-input" step="any" min="${rb.lo}" max="${rb.hi}">` : ""}
      </div>`;
  }
  const buttons = presets.map((p, k) => `<button type="button" data-preset="${k}" data-testid="preset">${esc(p.name)}</button>`).join("");
  box.innerHTML = `<div class="helper"${angle ? "" : ' style="grid-template-columns:1fr"'}>
    <div>${controls}${presets.length ? `<div class="presets"><span class="hint">presets:</span>${buttons}</div>` : ""}</div>
    ${angle ? `<svg id="angle-fig" viewBox="-48 -48 96 96" width="96" height="96" aria-label="${esc(angle.name)}"></svg>` : ""}</div>`;
  if (angle) {
    $("#theta-slider").addEventListener("input", (e) => on.angle(Number(e.target.value), e.target));
    $("#theta-input").addEventListener("input", (e) => { const v = parseFloat(e.target.value); if (Number.isFinite(v)) on.angle(v, e.target); });
    if (angle.rate !== null) {
      $("#thetadot-slider").addEventListener("input", (e) => on.dim(angle.rate, Number(e.target.value), e.target));
      $("#thetadot-input").addEventListener("input", (e) => { const v = parseFloat(e.target.value); if (Number.isFinite(v)) on.dim(angle.rate, v, e.target); });
    }
  }
  box.querySelectorAll("[data-preset]").forEach((b) => b.addEventListener("click", () => on.preset(presets[Number(b.dataset.preset)].observation.slice())));
}

/** Sets cos θ and sin θ of `state` for an angle in degrees. */
export function setAngle(state, deg) {
  const t = (deg * Math.PI) / 180;
  state[angle.cos] = Math.cos(t);
  state[angle.sin] = Math.sin(t);
}

/** The angle of `state` in degrees, or null without an angle control. */
export const angleOf = (state, a = angle) => (a ? (Math.atan2(state[a.sin], state[a.cos]) * 180) / Math.PI : null);

/** Writes `state` into the helper's inputs (except `src`, being edited) and redraws the dial. */
export function syncHelper(state, src) {
  if (!angle || !$("#theta-slider")) return;
  const deg = angleOf(state);
  const ts = $("#theta-slider"), ti = $("#theta-input");
  if (ts !== src) ts.value = String(deg);
  if (ti !== src) ti.value = deg.toFixed(2);
  const rate = angle.rate === null ? 0 : state[angle.rate];
  if (angle.rate !== null) {
    const ws = $("#thetadot-slider"), wi = $("#thetadot-input");
    if (ws !== src) ws.value = String(rate);
    if (wi !== src) wi.value = String(rate);
  }
  drawDial(deg, rate, Math.hypot(state[angle.cos], state[angle.sin]));
}

/** A rod at the angle (0° up, counter-clockwise positive) and the rate as an arc at its end. */
function drawDial(deg, w, norm) {
  const fig = $("#angle-fig");
  if (!fig) return;
  const t = (deg * Math.PI) / 180, L = 34;
  const x = -L * Math.sin(t), y = -L * Math.cos(t);
  // Counter-clockwise positive; the arc's length grows with |rate| / 8.
  const frac = Math.max(-1, Math.min(1, w / 8)), span = frac * 1.4;
  const r = 42, a0 = -Math.PI / 2 - t, a1 = a0 - span;
  const ax = (a) => (r * Math.cos(a)).toFixed(2), ay = (a) => (r * Math.sin(a)).toFixed(2);
  const arc = Math.abs(frac) > 0.02
    ? `<path d="M ${ax(a0)} ${ay(a0)} A ${r} ${r} 0 0 ${span > 0 ? 0 : 1} ${ax(a1)} ${ay(a1)}" fill="none" stroke="#8a4fb8" stroke-width="2.2" marker-end="url(#arrowhead)"/>`
    : "";
  fig.innerHTML = `<defs><marker id="arrowhead" markerWidth="6" markerHeight="6" refX="3" refY="3" orient="auto"><path d="M0,0 L6,3 L0,6 z" fill="#8a4fb8"/></marker></defs>
    <circle r="46" fill="#fff" stroke="#e3e6eb"/><line x1="0" y1="-44" x2="0" y2="-38" stroke="#98a2b3"/>
    ${arc}<line x1="0" y1="0" x2="${x.toFixed(2)}" y2="${y.toFixed(2)}" stroke="#cc4c4c" stroke-width="7" stroke-linecap="round"/>
    <circle r="2.5" fill="#222"/>${Math.abs(norm - 1) > 0.02 ? `<text x="0" y="44" text-anchor="middle" font-size="8" fill="#d9480f">|(cos,sin)| = ${norm.toFixed(2)}</text>` : ""}`;
}
