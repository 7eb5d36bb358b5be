#!/usr/bin/env bash
# Splices a generated Markdown file into README.md between the markers
# <!-- results:NAME --> and <!-- /results:NAME --> (left unchanged when the markers are absent).
#   scripts/results-to-readme.sh demo docs/results/demo.md
set -euo pipefail
cd "$(dirname "$0")/.."
name=$1; file=$2
begin="<!-- results:$name -->"; end="<!-- /results:$name -->"
if ! grep -qF "$begin" README.md || ! grep -qF "$end" README.md; then
  echo "results-to-readme: README.md has no $begin ... $end markers; nothing changed" >&2
  exit 0
fi
tmp=$(mktemp)
awk -v b="$begin" -v e="$end" -v f="$file" '
  index($0, b) { print; while ((getline line < f) > 0) print line; skip = 1; next }
  index($0, e) { skip = 0 }
  !skip { print }
' README.md > "$tmp"
mv "$tmp" README.md
echo "results-to-readme: README.md section $name updated from $file"
