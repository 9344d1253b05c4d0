#!/usr/bin/env bash
# Here, after a device call of benchmarks/device_campaign.sh: each job's sweep directory brought back (FILES_AT/
# NAME.tar.xz.*) is committed stage by stage under reproduction/ (`discount-jax campaign ingest`), the report
# and the plan's table (reproduction/campaign/STATUS.md) are made again, and a job not yet done keeps its pieces, with its checkpoint, in reproduction/in-flight/ (committed:
# the next call's working tree carries them to any machine, in this session or a later one; removed once the job is
# done). Prints what to commit.
#   bash benchmarks/campaign_ingest.sh FILES_AT [COMMIT]
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
from=$1
commit=${2:-$(git rev-parse --short=12 HEAD)}
cli=${CLI:-.venv/bin/discount-jax}
mkdir -p reproduction/in-flight
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for first in "$from"/*.tar.xz.aa; do
  [ -e "$first" ] || continue
  name=$(basename "$first" .tar.xz.aa)
  mkdir -p "$work/$name" && cat "$from/$name".tar.xz.* | tar -xJ -C "$work/$name"
  $cli campaign ingest "$work/$name" --commit "$commit"
  git rm -q --ignore-unmatch reproduction/in-flight/"$name".tar.xz.* 2>/dev/null; rm -f reproduction/in-flight/"$name".tar.xz.*
  if [ ! -f "$work/$name/results.csv" ] && [ -d "$work/$name/checkpoints" ]; then
    cp "$from/$name".tar.xz.* reproduction/in-flight/ \
      && echo "$name: in flight, its state in reproduction/in-flight/ ($(du -ch reproduction/in-flight/"$name".tar.xz.* | tail -1 | cut -f1))"
  fi
done
$cli report reproduction --out reproduction --force
{ echo "# The campaign's plan and state"; echo
  echo "Made by \`discount-jax campaign status\` at commit \`$commit\` on $(date -u +%F). A job's measured minutes are"
  echo "its share of the GPU: each call's time over the programs that shared it (\`campaign.gpu_seconds\`)."
  echo; echo '```'; $cli campaign status; echo '```'; } > reproduction/campaign/STATUS.md.tmp
mv reproduction/campaign/STATUS.md.tmp reproduction/campaign/STATUS.md
du -sh reproduction/in-flight
git status --short reproduction
