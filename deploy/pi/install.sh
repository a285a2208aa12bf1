#!/usr/bin/env bash
# Install unjam on a Raspberry Pi (or any Debian host) with its systemd units.
# Usage: sudo deploy/pi/install.sh [path-to-unjam-checkout]
set -euo pipefail
src="${1:-$(cd "$(dirname "$0")/../.." && pwd)}"
python3 -c 'import sys; assert sys.version_info >= (3, 11), "unjam needs Python >= 3.11"'
python3 -m venv /opt/unjam
/opt/unjam/bin/pip install --upgrade pip
/opt/unjam/bin/pip install "$src"
install -d /etc/unjam
[ -f /etc/unjam/unjam.env ] || install -m 0644 "$src/deploy/pi/unjam.env" /etc/unjam/unjam.env
install -m 0644 "$src/deploy/pi/unjam-agent@.service" /etc/systemd/system/
install -m 0644 "$src/deploy/pi/unjam-router.service" /etc/systemd/system/
systemctl daemon-reload
echo "installed; put the site's scenario at /etc/unjam/site.toml, edit /etc/unjam/unjam.env,"
echo "then: systemctl enable --now unjam-agent@<robot id>   (and unjam-router on the hub)"
