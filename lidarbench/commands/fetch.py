"""`lidarbench fetch`: put a sequence's files where the server and viewer look for them."""

from __future__ import annotations

import argparse
import hashlib
import shutil
from pathlib import Path

from lidarbench.commands._common import fail, print_json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "fetch",
        help="download a sequence's bag (when online) and check its ground truth",
        description="Check the shipped ground-truth files of a sequence against the manifest's sha256, copy them "
        "to DATA/sequences/NAME/ground_truth/, and download the bag from the dataset's link into "
        "DATA/sequences/NAME/ (the links are SharePoint pages: where a direct download is refused, the command "
        "says where to save the file you download in a browser).",
    )
    p.add_argument("sequence", help="sequence name, e.g. Indoor06")
    p.add_argument("--data", type=Path, default=Path("var"), help="data directory (default ./var)")
    p.add_argument("--no-bag", action="store_true", help="only check and copy the ground truth")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.manifest import load_manifest

    manifest = load_manifest()
    seq = manifest.sequence(args.sequence)
    dest = args.data / "sequences" / seq.name
    copied = []
    for f in seq.ground_truth.files:
        source = manifest.resolve(f.path)
        digest = hashlib.sha256(source.read_bytes()).hexdigest()
        if digest != f.sha256:
            return fail(f"{source}: sha256 {digest} differs from the manifest's {f.sha256}")
        (dest / "ground_truth").mkdir(parents=True, exist_ok=True)
        copied.append(str(shutil.copy2(source, dest / "ground_truth" / source.name)))
    bag = {"url": seq.bag_url, "size_gb": seq.size_gb, "status": "skipped"}
    if not args.no_bag:
        bag["status"] = _download(seq.bag_url, dest / f"{seq.name}.bag", seq.size_gb)
    if args.json:
        print_json({"sequence": seq.name, "ground_truth": copied, "bag": bag, "directory": str(dest)})
        return 0
    for c in copied:
        print(f"ground truth ok: {c}")
    print(f"bag: {bag['status']}")
    return 0 if bag["status"] in ("skipped", "downloaded", "present") else 1


def _download(url: str, target: Path, size_gb: float) -> str:
    import urllib.error
    import urllib.request

    from tqdm import tqdm

    if target.exists():
        return "present"
    part = target.with_suffix(".part")
    try:
        with urllib.request.urlopen(url, timeout=20) as response:
            kind = response.headers.get("Content-Type", "")
            if "html" in kind:
                return (f"the link answers with a web page, not the bag: open {url} in a browser, download the "
                        f"{size_gb:.1f} GB file and save it as {target}")
            total = int(response.headers.get("Content-Length", 0)) or None
            target.parent.mkdir(parents=True, exist_ok=True)
            with open(part, "wb") as out, tqdm(total=total, unit="B", unit_scale=True, desc=target.name) as bar:
                while chunk := response.read(1 << 20):
                    out.write(chunk)
                    bar.update(len(chunk))
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        part.unlink(missing_ok=True)
        return f"could not download ({exc}); download {url} in a browser and save it as {target}"
    part.rename(target)
    return "downloaded"
