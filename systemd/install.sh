#!/usr/bin/env bash
# Install vlp-rig as a headless service on 64-bit Raspberry Pi OS (Bookworm or Trixie). Run as
# root from a checkout of the repository:   sudo systemd/install.sh
# `systemd/install.sh --check` runs only the checks of the system (no root needed).
#
# It refuses a 32-bit OS, a release whose apt Python it does not know, and a boot config that
# does not load the camera, each with one line. It installs the apt packages the camera needs
# (picamera2, simplejpeg, numpy and PiDNG come from apt, never pip: simplejpeg is compiled against
# apt's numpy), creates the vlp-rig system user (groups video and dialout), a virtual environment
# in /opt/vlp-rig/venv made with --system-site-packages so those apt packages are visible, and
# installs only what apt lacks into it, with a constraints file that pins numpy to the system's
# (so pip picks an OpenCV, SciPy and onnxruntime built for it, as wheels). It writes
# /etc/vlp-rig/rig.toml (unless one exists) and the systemd unit, runs `vlp-rig doctor`, then
# enables and starts the service. Running it again upgrades the package and keeps the config.
set -euo pipefail

PREFIX=/opt/vlp-rig
CONFIG_DIR=/etc/vlp-rig
DATA_DIR=/var/lib/vlp-rig
UNIT=/etc/systemd/system/vlp-rig.service
SRC="$(cd "$(dirname "$0")/.." && pwd)"
# What the checks read; the tests point them at a fake system.
ROOT="${VLP_RIG_ROOT:-}"
SYSTEM_PYTHON="${VLP_RIG_PYTHON:-/usr/bin/python3}"
# The wheels the Pi must never build from source (hours on a Pi, or no compiler at all).
COMPILED="numpy,scipy,opencv-python-headless,onnxruntime,rawpy"

refuse() {
    echo "install.sh: $*" >&2
    exit 1
}

check_system() {
    local arch codename want have config
    arch="${VLP_RIG_ARCH:-$(dpkg --print-architecture 2>/dev/null || uname -m)}"
    case "$arch" in
        arm64|aarch64) ;;
        armhf|armel|armv6l|armv7l) refuse "32-bit Raspberry Pi OS ($arch): install the 64-bit image (arm64); onnxruntime and OpenCV have no 32-bit ARM wheels" ;;
        *) refuse "this is $arch, not a 64-bit Raspberry Pi OS (arm64): the installer is for the Pi (elsewhere: make setup)" ;;
    esac
    codename="$(. "$ROOT/etc/os-release" 2>/dev/null && echo "${VERSION_CODENAME:-}")"
    case "$codename" in
        bookworm) want=3.11 ;;
        trixie) want=3.13 ;;
        *) refuse "release '${codename:-unknown}' is neither Bookworm nor Trixie: its apt Python and numpy are untested" ;;
    esac
    have="$("$SYSTEM_PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || echo none)"
    [[ $have == "$want" ]] || refuse "$codename ships Python $want, but $SYSTEM_PYTHON is $have: apt's picamera2 is built for $want"
    config=""
    for candidate in "$ROOT/boot/firmware/config.txt" "$ROOT/boot/config.txt"; do
        [[ -e $candidate ]] && { config="$candidate"; break; }
    done
    [[ -n $config ]] || refuse "no /boot/firmware/config.txt: is this Raspberry Pi OS?"
    grep -Eq '^[[:space:]]*(camera_auto_detect=1|dtoverlay=imx219)' "$config" \
        || refuse "no camera overlay in $config: add camera_auto_detect=1 (or dtoverlay=imx219) and reboot"
    echo "system: $codename, $arch, Python $have, camera overlay in $config"
}

check_system
if [[ ${1:-} == --check ]]; then
    exit 0
fi

if [[ $EUID -ne 0 ]]; then
    echo "install.sh: run as root (sudo $0)" >&2
    exit 1
fi

echo "== apt packages"
apt-get update
apt-get install -y --no-install-recommends python3-venv python3-pip python3-picamera2 python3-pidng \
    python3-numpy python3-simplejpeg

echo "== user vlp-rig"
if ! id vlp-rig >/dev/null 2>&1; then
    useradd --system --home-dir "$DATA_DIR" --no-create-home --shell /usr/sbin/nologin vlp-rig
fi
usermod -a -G video,dialout vlp-rig

echo "== $PREFIX"
install -d -m 0755 "$PREFIX"
if [[ ! -x $PREFIX/venv/bin/python ]]; then
    python3 -m venv --system-site-packages "$PREFIX/venv"
fi
"$PREFIX/venv/bin/pip" install --upgrade pip
# A pip copy of numpy or PiDNG in the venv would shadow the apt one picamera2 needs (a numpy of
# the other major version breaks `import picamera2`: "numpy.dtype size changed").
for shadow in numpy pidng; do
    if "$PREFIX/venv/bin/pip" show "$shadow" 2>/dev/null | grep -q "^Location: $PREFIX"; then
        "$PREFIX/venv/bin/pip" uninstall -y "$shadow"
    fi
done
NUMPY="$("$SYSTEM_PYTHON" -c 'import numpy; print(numpy.__version__)')"
echo "numpy==$NUMPY" > "$PREFIX/constraints.txt"     # apt's numpy stays; the rest is chosen to fit it
echo "   numpy $NUMPY from apt; the rest as wheels built for it"
"$PREFIX/venv/bin/pip" install --upgrade --upgrade-strategy only-if-needed \
    --constraint "$PREFIX/constraints.txt" --only-binary "$COMPILED" "$SRC"
install -m 0644 "$SRC/README.md" "$PREFIX/README.md"

echo "== $CONFIG_DIR/rig.toml"
install -d -m 0755 "$CONFIG_DIR"
if [[ ! -e $CONFIG_DIR/rig.toml ]]; then
    # Only what differs from the defaults; `vlp-rig config example` lists every key.
    cat > "$CONFIG_DIR/rig.toml" <<TOML
# vlp-rig on this Raspberry Pi. Every key with its default: vlp-rig config example
[camera]
backend = "picamera2"

[servo]
backend = "herkulex-bridge"
port = "/dev/ttyACM0"      # the Arduino Uno bridge

[display]
backend = "nextion"
port = "/dev/serial0"      # the GPIO UART (enable it with raspi-config, serial console off)

[capture]
data_dir = "$DATA_DIR/captures"

[daemon]
socket = "/run/vlp-rig/ctl.sock"
socket_group = "vlp-rig"   # members of the vlp-rig group may use vlp-rig ctl (socket 0660)
TOML
    chmod 0644 "$CONFIG_DIR/rig.toml"
    echo "   wrote $CONFIG_DIR/rig.toml: check the ports for this rig"
else
    echo "   kept the existing $CONFIG_DIR/rig.toml"
fi
"$PREFIX/venv/bin/vlp-rig" config check "$CONFIG_DIR/rig.toml" || echo "   fix $CONFIG_DIR/rig.toml before starting"

echo "== data in $DATA_DIR"
install -d -m 0750 -o vlp-rig -g vlp-rig "$DATA_DIR" "$DATA_DIR/captures"

echo "== vlp-rig doctor"
"$PREFIX/venv/bin/vlp-rig" doctor --config "$CONFIG_DIR/rig.toml" || echo "   doctor found something to mend (above)"

echo "== systemd unit"
install -m 0644 "$SRC/systemd/vlp-rig.service" "$UNIT"
if command -v systemd-analyze >/dev/null; then
    systemd-analyze verify "$UNIT"
fi
systemctl daemon-reload
systemctl enable vlp-rig.service
systemctl restart vlp-rig.service
echo "installed: systemctl status vlp-rig; journalctl -u vlp-rig -f;"
echo "control:   $PREFIX/venv/bin/vlp-rig ctl --socket /run/vlp-rig/ctl.sock status"
echo "           as a member of the vlp-rig group (sudo usermod -a -G vlp-rig \$USER, then log in again)"
