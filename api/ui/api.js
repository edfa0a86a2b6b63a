// The REST API with the signed-in bearer token; every failure becomes an ApiError with the server's message.

export class ApiError extends Error {
  constructor(status, info) {
    super(info?.message || `HTTP ${status}`);
    this.status = status;
    this.code = info?.code || `http.${status}`;
    this.problems = info?.problems || [];
  }
}

export function makeApi(getToken) {
  async function call(method, url, body, extraHeaders = {}, options = {}) {
    const headers = { Authorization: `Bearer ${getToken()}`, Accept: "application/json", ...extraHeaders };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let r;
    try {
      r = await fetch(url, {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        cache: "no-store",
        ...options,
      });
    } catch (e) {
      throw new ApiError(0, { code: "network", message: `the service did not answer (${e.message})` });
    }
    const text = await r.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = null;
    }
    if (!r.ok) throw new ApiError(r.status, data?.error || { message: text || r.statusText });
    return data;
  }
  return {
    get: (url) => call("GET", url),
    post: (url, body, headers, options) => call("POST", url, body, headers, options),
  };
}
