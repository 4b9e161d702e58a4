// The bearer-token form: shown on a 401 (or by the header button); a new token reloads the models.

import { $ } from "./format.js";
import { auth, setToken } from "./api.js";
import { clearError, setConn, showError } from "./status.js";

function onUnauthorized(err) {
  auth.blocked = true;
  $("#token-form").hidden = false;
  const hint = auth.token ? "the token was refused" : "this server needs a token: enter it above or open the page with ?token=…";
  showError(`${err.status}: ${err.message}\n→ ${hint}`);
  setConn(false, "needs token");
  $("#token-input").focus();
}

/** Wires the form; `reload` runs after a token is entered. */
export function initTokenForm(reload) {
  auth.onUnauthorized = onUnauthorized;
  $("#token-toggle").addEventListener("click", () => {
    const f = $("#token-form");
    f.hidden = !f.hidden;
    if (!f.hidden) $("#token-input").focus();
  });
  $("#token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    setToken($("#token-input").value.trim());
    clearError();
    reload();
  });
  if (auth.token) $("#token-input").value = auth.token;
}
