// Client-side sorting of the leaderboard: clicking a header sorts in place instead of reloading.
// Without JavaScript the header links reload the page sorted by the server (same order rules).
(function () {
  "use strict";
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
    rows.sort((a, b) => {
      const va = value(a, key, type), vb = value(b, key, type);
      if (va === null && vb === null) return 0;
      if (va === null) return 1;  // N/A last in both directions, as on the server
      if (vb === null) return -1;
      const cmp = type === "num" ? va - vb : String(va).localeCompare(String(vb));
      return order === "asc" ? cmp : -cmp;
    });
    rows.forEach((r, i) => { body.appendChild(r); r.cells[0].textContent = String(i + 1); });
    table.querySelectorAll("th").forEach((h) => h.classList.remove("sorted-asc", "sorted-desc"));
    th.classList.add("sorted-" + order);
    table.dataset.sort = key;
    table.dataset.order = order;
    const url = new URL(window.location.href);
    url.searchParams.set("sort", key);
    url.searchParams.set("order", order);
    window.history.replaceState(null, "", url);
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
