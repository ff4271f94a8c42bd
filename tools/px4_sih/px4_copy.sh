#!/usr/bin/env bash
# A runnable private copy of /work/shared/sitl/px4: there the bin/px4-* "links" are 3-byte
# files containing "px4" (not symlinks, not executable), so rcS fails with
# "px4-param: Permission denied" and "no autostart file found" and PX4 exits at once.
# Usage: px4_copy.sh [DEST]  (default /tmp/px4_sih_copy); then DEST/run.sh WORKDIR N as usual.
set -euo pipefail
SRC=/work/shared/sitl/px4; DEST=${1:-/tmp/px4_sih_copy}
rm -rf "$DEST"; mkdir -p "$DEST/bin"
cp -r "$SRC/etc" "$SRC/test_data" "$SRC/run.sh" "$DEST/"; chmod -R u+w "$DEST"
cp "$SRC/bin/px4" "$DEST/bin/px4"; chmod u+wx "$DEST/bin/px4"
for f in "$SRC"/bin/px4-*; do
  n=$(basename "$f")
  if [ "$(cat "$f")" = px4 ]; then ln -s px4 "$DEST/bin/$n"; else cp "$f" "$DEST/bin/$n"; fi
done
echo "$DEST"
