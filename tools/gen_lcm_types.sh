#!/usr/bin/env bash
# Generate the LCM message code from lcmtypes/*.lcm (one generation script for all languages).
#   Python: $GEN/python/atlas_lcm/*.py, made importable by a .pth file in the venv.
#   Java:   $GEN/atlas_lcm.jar (needs javac and the lcm.jar shipped with the lcm wheel), for lcm-spy.
set -euo pipefail
VENV=${VENV:-.venv}
GEN=${GEN:-build/lcmgen}
root=$(pwd)
rm -rf "$GEN/python" "$GEN/java"
mkdir -p "$GEN/python" "$GEN/java"
"$VENV/bin/lcm-gen" -p --ppath "$GEN/python" lcmtypes/*.lcm
site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$root/$GEN/python" > "$site/atlas_lcm_generated.pth"
lcmjar=$("$VENV/bin/python" - <<'PY'
import os, sysconfig
p = os.path.join(sysconfig.get_paths()["purelib"], "share", "java", "lcm.jar")
print(p if os.path.exists(p) else "")
PY
)
if command -v javac >/dev/null 2>&1 && [ -n "$lcmjar" ]; then
  "$VENV/bin/lcm-gen" -j --jpath "$GEN/java" lcmtypes/*.lcm
  mkdir -p "$GEN/java/classes"
  javac -nowarn -cp "$lcmjar" -d "$GEN/java/classes" $(find "$GEN/java" -name '*.java')
  jar cf "$GEN/atlas_lcm.jar" -C "$GEN/java/classes" .
  echo "$lcmjar" > "$GEN/lcm_jar_path"
  echo "lcm types: python + java ($GEN/atlas_lcm.jar)"
else
  echo "lcm types: python only (no javac or lcm.jar: lcm-spy will not decode)"
fi
