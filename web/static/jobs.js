// Live job rows: while a job is queued or running, GET /api/jobs every 2 s and update each row's status,
// progress, stage and log in place. Nothing else on the page is touched, so a half-filled start form stays
// as typed and an opened log stays open.
(function () {
  "use strict";
  const table = document.getElementById("jobs");
  if (!table) return;
  const body = table.tBodies[0];
  const admin = table.dataset.admin === "true";
  const ACTIVE = ["queued", "starting", "running"];

  function text(el, value) { if (el.textContent !== value) el.textContent = value; }

  function actions(job) {
    if (!admin) return "";
    const action = ACTIVE.includes(job.status) ? "cancel" : "rerun";
    return '<form method="post" action="/jobs/' + job.id + "/" + action + '" class="inline"><button type="submit">' +
      (action === "cancel" ? "cancel" : "re-run") + "</button></form>";
  }

  function newRow(job) {
    const row = document.createElement("tr");
    row.dataset.jobId = String(job.id);
    row.innerHTML = "<td></td><td></td><td></td><td class=\"status\"></td>" +
      '<td class="progress"><progress max="100" value="0"></progress> <span class="pct"></span></td>' +
      '<td class="stage"></td><td class="log"></td><td class="actions"></td>';
    text(row.cells[0], String(job.id) + (job.rerun_of ? " (re-run of " + job.rerun_of + ")" : ""));
    text(row.cells[1], job.kind);
    text(row.cells[2], job.sequence || "");
    const empty = body.querySelector("tr.empty");
    if (empty) empty.remove();
    body.insertBefore(row, body.firstChild);
    return row;
  }

  function update(row, job) {
    row.className = "job-" + job.status;
    const status = row.querySelector("td.status");
    const wanted = job.status + (job.error ? "\n" + job.error : "");
    if (status.dataset.shown !== wanted) {
      status.dataset.shown = wanted;
      status.textContent = job.status;
      if (job.error) {
        status.appendChild(document.createElement("br"));
        const err = document.createElement("span");
        err.className = "error";
        err.textContent = job.error;
        status.appendChild(err);
      }
    }
    row.querySelector("progress").value = job.progress;
    text(row.querySelector(".pct"), Math.round(job.progress) + "%");
    text(row.querySelector("td.stage"), (job.stage || "") + (job.message ? ": " + job.message : ""));
    const log = row.querySelector("td.log");
    if (job.log_tail) {
      let details = log.querySelector("details");
      if (!details) {
        details = document.createElement("details");
        details.innerHTML = "<summary></summary><pre></pre>";
        log.appendChild(details);
      }
      text(details.querySelector("summary"), job.log_tail.split("\n").filter((l) => l).length + " lines");
      text(details.querySelector("pre"), job.log_tail);  // details.open is left as the user set it
    }
    const cell = row.querySelector("td.actions");
    const kind = ACTIVE.includes(job.status) ? "active" : "done";
    if (cell.dataset.kind !== kind) { cell.dataset.kind = kind; cell.innerHTML = actions(job); }
  }

  let timer = null;
  function poll() {
    fetch("/api/jobs?limit=50", { headers: { Accept: "application/json" }, credentials: "same-origin" })
      .then((r) => (r.ok ? r.json() : Promise.reject(new Error("HTTP " + r.status))))
      .then((jobs) => {
        jobs.slice().reverse().forEach((job) => {
          const row = body.querySelector('tr[data-job-id="' + job.id + '"]') || newRow(job);
          update(row, job);
        });
        table.dataset.updated = String(Date.now());
        schedule(jobs.some((j) => ACTIVE.includes(j.status)) ? 2000 : 10000);
      })
      .catch(() => schedule(5000));
  }
  function schedule(ms) { clearTimeout(timer); timer = setTimeout(poll, ms); }
  body.querySelectorAll("tr[data-job-id] td.actions").forEach((cell) => {
    const status = cell.parentElement.className.replace("job-", "");
    cell.dataset.kind = ACTIVE.includes(status) ? "active" : "done";
  });
  const busy = Array.from(body.rows).some((r) => ACTIVE.some((s) => r.classList.contains("job-" + s)));
  schedule(busy ? 1000 : 10000);
})();
