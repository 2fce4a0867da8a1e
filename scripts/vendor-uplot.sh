#!/usr/bin/env bash
# Refresh the uPlot build the submission page serves from /static (no CDN: pages must work offline).
# Usage: scripts/vendor-uplot.sh [VERSION]   (needs npm; the files are committed, so running the server does not)
set -euo pipefail
version=${1:-1.6.32}
here=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack "uplot@$version" --silent >/dev/null && tar xzf "uplot-$version.tgz")
dest="$here/web/static/vendor/uplot"
mkdir -p "$dest"
cp "$tmp/package/dist/uPlot.iife.min.js" "$tmp/package/dist/uPlot.min.css" "$tmp/package/LICENSE" "$dest/"
echo "uPlot $version (MIT, npm package 'uplot'), served from /static so pages work offline; refresh with scripts/vendor-uplot.sh" > "$dest/VERSION"
