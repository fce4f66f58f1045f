// The public API, as any client calls it: JSON / GeoJSON over fetch, the operator key (if one
// was entered) as `Authorization: Bearer ...`, problem details turned into ApiError.

const KEY_STORAGE = "driftloc.apiKey";
const ACCEPT = "application/geo+json, application/json;q=0.9, application/problem+json;q=0.8";

export function apiKey() {
  return sessionStorage.getItem(KEY_STORAGE) ?? "";
}

export function setApiKey(key) {
  if (key) sessionStorage.setItem(KEY_STORAGE, key);
  else sessionStorage.removeItem(KEY_STORAGE);
}

export class ApiError extends Error {
  constructor(status, problem, url) {
    super(problem?.detail ?? problem?.title ?? `HTTP ${status} from ${url}`);
    this.status = status;
    this.problem = problem;
  }

  get needsKey() {
    return this.status === 401 || this.status === 403;
  }
}

export async function getJSON(path) {
  const headers = { Accept: ACCEPT };
  const key = apiKey();
  if (key) headers.Authorization = `Bearer ${key}`;
  const url = new URL(path, document.baseURI);
  const response = await fetch(url, { headers });
  if (!response.ok) {
    const problem = await response.json().catch(() => null);
    throw new ApiError(response.status, problem, url.pathname);
  }
  return response.json();
}

/** Every item of a paginated list, following `next`. */
export async function getAll(path) {
  const items = [];
  for (let url = path; url; ) {
    const page = await getJSON(url);
    items.push(...page.items);
    url = page.next;
  }
  return items;
}

const id = (s) => encodeURIComponent(s);

export const api = {
  models: () => getAll("models?limit=1000"),
  regions: (modelId) => getJSON(`models/${id(modelId)}/regions`),
  cells: (modelId) => getJSON(`models/${id(modelId)}/cells`),
  drifters: () => getAll("drifters?limit=1000"),
  track: (drifterId) => getJSON(`drifters/${id(drifterId)}/track?format=geojson`),
  logs: (drifterId) => getAll(`drifters/${id(drifterId)}/logs?limit=1000`),
  // default time: the drifter's expected surfacing when it lies ahead, else now
  prediction: (drifterId) => getJSON(`drifters/${id(drifterId)}/prediction`),
};
