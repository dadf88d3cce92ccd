// The page's entry point: takes a token from the URL fragment, picks the view from the path
// (/ = the jobs, /jobs/<id> = one job) and asks for the token whenever the API says 401.

import { token, takeTokenFromFragment, Unauthorized } from "./api.js";
import { h } from "./dom.js";
import { jobsView } from "./jobs.js";
import { jobView } from "./job.js";

const main = document.getElementById("main");
const forget = document.getElementById("forget");
let current = null; // the view shown: {stop()}

function show(view) {
  current?.stop();
  current = view;
}

/** The token form, in place of any data: nothing is shown until the API accepts a token. */
function askForToken(refused) {
  show(null);
  const input = h("input", {
    id: "token", type: "password", autocomplete: "off", required: true, size: "40",
    "aria-describedby": "token-help",
  });
  const form = h(
    "form",
    { id: "token-form", class: "card narrow" },
    h("h2", {}, "This server needs its token"),
    h("p", { id: "token-help", class: "muted" },
      "The token is kept in this tab only (sessionStorage) and sent as the bearer header. ",
      "A link can carry it as ", h("code", {}, "/#token=…"), "."),
    refused ? h("p", { class: "error", role: "alert" }, "That token was refused.") : null,
    h("label", { for: "token" }, "Token "), input, " ",
    h("button", { type: "submit" }, "Use token"),
  );
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    token.set(input.value.trim());
    route();
  });
  main.replaceChildren(form);
  forget.hidden = true;
  input.focus();
}

function onError(err) {
  if (err instanceof Unauthorized) {
    askForToken(Boolean(token.get()));
    return true;
  }
  return false;
}

function route() {
  const m = location.pathname.match(/^\/jobs\/([0-9a-f]{12})$/);
  forget.hidden = !token.get();
  show(m ? jobView(main, m[1], onError) : jobsView(main, onError));
}

forget.addEventListener("click", () => {
  token.clear();
  location.reload();
});
takeTokenFromFragment();
route();
