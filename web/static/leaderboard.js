// The leaderboard with JavaScript: a filter applies as soon as it changes (the same GET the Apply button
// sends without JavaScript), and clicking a header sorts in place instead of reloading. Ranks are the
// server's and never renumbered: sorting by CPU shows who is fastest, not a new ranking.
(function () {
  "use strict";
  const filters = document.getElementById("filters");
  if (filters) {
    filters.classList.add("live");
    filters.querySelectorAll("select").forEach((select) => {
      select.addEventListener("change", () => filters.requestSubmit ? filters.requestSubmit() : filters.submit());
    });
  }
  const table = document.getElementById("leaderboard");
  if (!table) return;
  const body = table.tBodies[0];

  function value(row, key, type) {
    const raw = row.getAttribute("data-" + key);
    if (type === "num") return raw === "" || raw === null ? null : Number(raw);
    return raw || "";
  }

  function sortBy(th, order) {
    const key = th.dataset.key, type = th.dataset.type;
    const rows = Array.from(body.rows).filter((r) => r.dataset.method !== undefined);
    const original = new Map(rows.map((r, i) => [r, i]));
    rows.sort((a, b) => {
      const va = value(a, key, type), vb = value(b, key, type);
      if (va === null && vb === null) return original.get(a) - original.get(b);
      if (va === null) return 1;  // N/A and unranked last in both directions, as on the server
      if (vb === null) return -1;
      const cmp = type === "num" ? va - vb : String(va).localeCompare(String(vb));
      return (order === "asc" ? cmp : -cmp) || original.get(a) - original.get(b);
    });
    rows.forEach((r) => body.appendChild(r));
    table.querySelectorAll("th").forEach((h) => h.classList.remove("sorted-asc", "sorted-desc"));
    th.classList.add("sorted-" + order);
    table.dataset.sort = key;
    table.dataset.order = order;
    const url = new URL(window.location.href);
    url.searchParams.set("sort", key);
    url.searchParams.set("order", order);
    window.history.replaceState(null, "", url);
    if (filters) {
      filters.querySelector("input[name=sort]").value = key;
      filters.querySelector("input[name=order]").value = order;
    }
    document.querySelectorAll("#export-csv, #export-json").forEach((a) => {
      const link = new URL(a.href);
      link.searchParams.set("sort", key);
      link.searchParams.set("order", order);
      a.href = link.toString();
    });
  }

  table.querySelectorAll("th[data-key]").forEach((th) => {
    const link = th.querySelector("a");
    if (!link) return;
    link.addEventListener("click", (event) => {
      event.preventDefault();
      const same = table.dataset.sort === th.dataset.key;
      sortBy(th, same && table.dataset.order === "asc" ? "desc" : "asc");
    });
  });
})();
