// The /v1 API as the page uses it: the token (sessionStorage, sent as the bearer header) and
// errors in the API's own shape, {detail, field}.

const TOKEN_KEY = "tcgen.token";

export class Unauthorized extends Error {}

export class ApiError extends Error {
  constructor(status, body) {
    super(body.detail || `HTTP ${status}`);
    this.status = status;
    this.field = body.field ?? null;
  }
}

export const token = {
  get: () => sessionStorage.getItem(TOKEN_KEY),
  set: (value) => sessionStorage.setItem(TOKEN_KEY, value),
  clear: () => sessionStorage.removeItem(TOKEN_KEY),
};

/** A link's `#token=...` (never sent to the server) moves into sessionStorage and out of the
 * address bar, so it is neither bookmarked nor left in the history. */
export function takeTokenFromFragment() {
  const params = new URLSearchParams(location.hash.slice(1));
  const value = params.get("token");
  if (value) {
    token.set(value);
    history.replaceState(null, "", location.pathname + location.search);
  }
}

/** fetch() with the token; throws Unauthorized on 401 and ApiError on any other failure. */
export async function request(path, { method = "GET", body } = {}) {
  const headers = {};
  const t = token.get();
  if (t) headers.Authorization = `Bearer ${t}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const r = await fetch(path, { method, body, headers, cache: "no-store" });
  if (r.status === 401) throw new Unauthorized((await r.json()).detail);
  if (!r.ok) {
    let err;
    try {
      err = await r.json();
    } catch {
      err = { detail: `${r.status} ${r.statusText}`, field: null };
    }
    throw new ApiError(r.status, err);
  }
  return r;
}

export const getJSON = async (path) => (await request(path)).json();

/** A file of the API as an object URL (an <img> or a link cannot send the bearer header). */
export async function blobURL(path) {
  return URL.createObjectURL(await (await request(path)).blob());
}
