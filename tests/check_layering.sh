#!/usr/bin/env bash
# Fails when an include points "up" the module graph (ARCHITECTURE.md): engine and robot are
# leaves, server uses both; engine knows no OpenCV, sockets or Boost; robot uses only engine/core.
set -u
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bad=0
check() {  # folder, forbidden regex, reason[, allowed regex: exceptions to the forbidden one]
  hits=$(grep -rnE "^\s*#\s*include\s*[<\"]($2)" "$1" --include='*.hpp' --include='*.cpp' 2>/dev/null)
  [ -n "${4:-}" ] && hits=$(printf '%s\n' "$hits" | grep -vE "#\s*include\s*[<\"]($4)[>\"]")
  if [ -n "$hits" ]; then
    echo "layering: $3:"
    echo "$hits"
    bad=1
  fi
}
check engine 'robot/|server/|opencv|boost|dds/|mujoco' "engine/ must stay pure computation"
# Two exceptions, both dependency-free: engine/rng.hpp, the portable generator the simulator's worlds
# need to be the same on every machine, and engine/se2.hpp, planar poses (built into relnwm_core).
check robot 'server/|engine/(train/|[a-z0-9_]+\.hpp)' "robot/ may use engine/core (and engine/rng.hpp, engine/se2.hpp) only, never server/" \
  'engine/(rng|se2)\.hpp'
check engine/core 'engine/[a-z0-9_]+\.hpp' "engine/core must not include the rest of engine"
# The HTTP core (relnwm_http) knows no navigator, robot or engine: it links relnwm_core only.
check server/http 'server/(cli|eval|navigator)|robot/|engine/(train/|[a-z0-9_]+\.hpp)' "server/http may use engine/core only"
[ $bad -eq 0 ] && echo "layering: ok"
exit $bad
