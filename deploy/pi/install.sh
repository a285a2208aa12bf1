#!/usr/bin/env bash
# Install unjam on a Raspberry Pi (or any Debian host) with its systemd units.
# Usage: sudo deploy/pi/install.sh [--certs DIR --as WHO] [path-to-unjam-checkout]
#   --certs DIR --as robot-3   install robot 3's certificate and key from DIR (unjam certs
#                              init) into /etc/unjam/certs, with the fleet's CA
#   --certs DIR --as router    the hub: the router's certificate and key, and every
#                              robot's certificate (not their keys) for its access control
#
# Makes the unprivileged system user `unjam` the units run as, a venv in /opt/unjam
# with the package, /etc/unjam/unjam.env (kept if it exists), /var/log/unjam, and the
# units in /etc/systemd/system. Then it reloads systemd.
#
# No-start mode: UNJAM_NO_START=1 installs the same files but does not touch the
# running systemd (no daemon-reload, nothing enabled or started): for an image being
# built, or a chroot, where systemd does not run. Boot it, then `systemctl daemon-reload`.
set -euo pipefail
certs="" who=""
while [ $# -gt 0 ]; do
    case "$1" in
        --certs) certs="$2"; shift 2 ;;
        --as) who="$2"; shift 2 ;;
        *) break ;;
    esac
done
if [ -n "$certs" ] && [ -z "$who" ]; then
    echo "install.sh: --certs needs --as robot-<id> (or router, backend, recorder, operator, viewer)" >&2
    exit 2
fi
src="${1:-$(cd "$(dirname "$0")/../.." && pwd)}"
python3 -c 'import sys; assert sys.version_info >= (3, 11), "unjam needs Python >= 3.11"'
if ! getent passwd unjam >/dev/null; then
  useradd --system --user-group --home-dir /nonexistent --no-create-home \
    --shell /usr/sbin/nologin unjam
fi
python3 -m venv /opt/unjam
/opt/unjam/bin/pip install --upgrade pip
/opt/unjam/bin/pip install "$src"
install -d -m 0755 /etc/unjam
[ -f /etc/unjam/unjam.env ] || install -m 0644 "$src/deploy/pi/unjam.env" /etc/unjam/unjam.env
install -d -m 0750 -o unjam -g unjam /var/log/unjam
if [ -n "$certs" ]; then
    for f in "$certs/ca.pem" "$certs/$who.pem" "$certs/$who.key"; do
        [ -f "$f" ] || { echo "install.sh: no $f" >&2; exit 2; }
    done
    install -d -m 0755 /etc/unjam/certs
    install -m 0644 "$certs/ca.pem" "$certs/$who.pem" /etc/unjam/certs/
    install -m 0600 -o unjam -g unjam "$certs/$who.key" /etc/unjam/certs/  # the units run as unjam
    if [ "$who" = router ]; then
        for f in "$certs"/robot-*.pem; do install -m 0644 "$f" /etc/unjam/certs/; done
    fi
    # the fleet's CA key (ca.key) never leaves the machine that made it
fi
install -m 0644 "$src/deploy/pi/unjam-agent@.service" /etc/systemd/system/
install -m 0644 "$src/deploy/pi/unjam-router.service" /etc/systemd/system/
if [ "${UNJAM_NO_START:-0}" = 1 ]; then
  echo "installed (no-start mode: systemd not reloaded)"
else
  systemctl daemon-reload
  echo "installed"
fi
echo "put the site's scenario at /etc/unjam/site.toml (readable by user unjam), edit"
echo "/etc/unjam/unjam.env, then: systemctl enable --now unjam-agent@<robot id>"
echo "(and unjam-router on the hub)"
