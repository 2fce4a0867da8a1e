// The submit form: once a file is chosen, the server reads its stamps and names the sequence whose ground
// truth spans them (POST /submit/suggest); the choice is filled in unless the user already picked one.
(function () {
  "use strict";
  const file = document.getElementById("file");
  const select = document.getElementById("sequence");
  const note = document.getElementById("suggestion");
  if (!file || !select || !note) return;
  let pickedByUser = select.value !== "";
  select.addEventListener("change", () => { pickedByUser = true; });

  file.addEventListener("change", () => {
    if (!file.files.length) return;
    const body = new FormData();
    body.append("file", file.files[0]);
    note.hidden = false;
    note.textContent = "Reading the file's time stamps…";
    fetch("/submit/suggest", { method: "POST", body: body })
      .then((r) => r.json())
      .then((found) => {
        if (!found.sequence) { note.textContent = "No sequence suggested: " + found.reason; return; }
        const pct = Math.round(100 * found.overlap);
        if (!pickedByUser || select.value === "") {
          select.value = found.sequence;
          note.textContent = "Sequence " + found.sequence + " chosen from the file's time stamps (" + pct +
            " % inside its ground truth's span); change it if that is wrong.";
        } else if (select.value !== found.sequence) {
          note.textContent = "The file's time stamps fall in " + found.sequence + " (" + pct + " %), not " +
            select.value + ": check the sequence.";
        } else {
          note.textContent = "The file's time stamps match " + found.sequence + ".";
        }
        note.dataset.sequence = found.sequence;
      })
      .catch(() => { note.textContent = "Could not read the file's stamps; pick the sequence."; });
  });
})();
