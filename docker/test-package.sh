#!/usr/bin/env bash
# The amd64 Debian package on a clean Debian 12: builds it (cpack in BUILD_DIR, default build-ci),
# makes a fresh bookworm tree with mmdebstrap, installs the package there with apt (which fetches
# its dependencies from Debian), and runs `relnwm serve` from it until the web UI answers.
#
#   docker/test-package.sh [BUILD_DIR]      needs root (chroot), Debian's mirror and ~800 MB in /tmp
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
build="${1:-build-ci}"
# shellcheck source=docker/apt-missing.sh
source docker/apt-missing.sh
apt_install_missing test-package mmdebstrap

[ -x "$build/relnwm" ] || { echo "test-package: $build/relnwm is not built" >&2; exit 1; }
(cd "$build" && cpack -G DEB >/dev/null)
deb="$(ls "$build"/relnwm_*_amd64.deb | tail -1)"
root="$(mktemp -d /tmp/relnwm-clean.XXXXXX)"
port=18$((RANDOM % 900 + 100))
cleanup() {
  pkill -f "relnwm serve --port $port" 2>/dev/null || true
  sleep 1
  umount "$root/proc" 2>/dev/null || umount -l "$root/proc" 2>/dev/null || true
  # never remove the tree while /proc is mounted in it
  if ! mountpoint -q "$root/proc"; then rm -rf "$root"; else echo "test-package: left $root (proc still mounted)" >&2; fi
}
trap cleanup EXIT
echo "test-package: installing $deb on a clean Debian 12 in $root"
mmdebstrap --quiet --variant=apt --include=ca-certificates \
  --customize-hook="copy-in $deb /tmp" \
  --customize-hook="chroot \"\$1\" apt-get install -y -qq /tmp/$(basename "$deb")" \
  bookworm "$root" http://deb.debian.org/debian
mount -t proc proc "$root/proc"  # the binary finds share/relnwm through /proc/self/exe
chroot "$root" /bin/sh -c "HOME=/root timeout 60 /usr/bin/relnwm serve --port $port" > "$root/serve.out" 2>&1 &
# the server's own page over loopback, with bash's /dev/tcp: HTTP 200 on the first line
answers() {
  exec 3<>"/dev/tcp/127.0.0.1/$port" 2>/dev/null || return 1
  printf 'GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n' >&3
  local status
  read -r status <&3 || true
  exec 3<&-
  [[ "$status" == "HTTP/1.1 200"* ]]
}
for _ in $(seq 60); do
  if answers; then
    grep '^serve:' "$root/serve.out"
    echo "test-package: relnwm serve runs from the installed package"
    exit 0
  fi
  sleep 1
done
cat "$root/serve.out" >&2
echo "test-package: relnwm serve did not answer" >&2
exit 1
