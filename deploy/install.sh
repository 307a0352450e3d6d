#!/usr/bin/env bash
# Install eventstl on a lab computer: a robot computer or the base station.
#
#   sudo deploy/install.sh robot ID --pki DIR [--fleet-file FILE] [--prefix DIR]
#   sudo deploy/install.sh base --pki DIR [--prefix DIR]
#   sudo deploy/install.sh robot ID|base --open ...  (an open network, on purpose: no TLS)
#   deploy/install.sh venv [--prefix DIR]          (only the virtual environment, no root)
#
# --pki DIR: a lab PKI made by `eventstl pki init` (deploy/README.md, "Security"). A robot gets
#        DIR/ca.pem and its own ID.pem and ID.key; the base gets ca.pem, base.pem, base.key and
#        every identity's certificate (*.pem, no other key: they decide who may do what). They
#        go to /etc/eventstl/pki; DIR/ca.key is never copied. Without --pki an existing
#        /etc/eventstl/pki is kept.
# --open: plain TCP with no authentication (the Zenoh configs zenoh-*.json5 and a unit drop-in
#        that uses them); anyone on the network can then command the robots.
#
# robot: a venv with eventstl in PREFIX (default /opt/eventstl), the service user `eventstl`
#        (in group dialout, to open the Create 2's serial port), /etc/eventstl/zenoh-robot.json5,
#        /etc/eventstl/robot-ID.env (from the fleet file's entry for ID), the udev rule for the
#        Create 2 cable and the eventstl-robot@.service unit. Enable it with
#        `systemctl enable --now eventstl-robot@ID`.
# base:  the venv, the user, /etc/eventstl/zenoh-base.json5, /etc/eventstl/base.env and the
#        eventstl-base.service unit.
# Existing files in /etc/eventstl are kept (edit them there); units and the udev rule are
# replaced. Run it from a checkout of eventstl: it installs that checkout.
#
# 64-bit only: piqp (the QP solver every robot runs) has no wheels for 32-bit ARM (armv7l,
# e.g. 32-bit Raspberry Pi OS); install a 64-bit OS (aarch64) on the robot computers. Spot
# (spottl, used by the base station for the automaton) ships wheels for x86-64 only in the
# versions eventstl needs, so the base station must be an x86-64 machine; on an aarch64 robot
# computer the robot role installs everything except Spot, which `eventstl robot` does not use.
set -euo pipefail

usage() {
    sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
}

die() {
    echo "install.sh: error: $*" >&2
    exit 2
}

role="${1:-}"
[ -n "$role" ] || usage
shift
robot_id=""
if [ "$role" = robot ]; then
    robot_id="${1:-}"
    [ -n "$robot_id" ] && [ "${robot_id#-}" = "$robot_id" ] || die "robot: give the robot id, e.g. install.sh robot r1"
    shift
fi
prefix=/opt/eventstl
fleet_file=""
pki_dir=""
open_network=false
while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) prefix="${2:?--prefix needs a directory}"; shift 2 ;;
        --fleet-file) fleet_file="${2:?--fleet-file needs a file}"; shift 2 ;;
        --pki) pki_dir="${2:?--pki needs a directory}"; shift 2 ;;
        --open) open_network=true; shift ;;
        -h|--help) usage ;;
        *) die "unknown argument $1" ;;
    esac
done
case "$role" in
    robot|base|venv) ;;
    *) die "the role must be robot, base or venv, not '$role'" ;;
esac

deploy_dir="$(cd "$(dirname "$0")" && pwd)"
source_dir="$(dirname "$deploy_dir")"
[ -f "$source_dir/pyproject.toml" ] || die "run install.sh from an eventstl checkout ($source_dir has no pyproject.toml)"

arch="$(uname -m)"
case "$arch" in
    x86_64|amd64|aarch64|arm64) ;;
    armv7l|armv6l|armhf|i386|i686)
        die "$arch is a 32-bit system: piqp has no wheels for it. Install a 64-bit OS (e.g. 64-bit Raspberry Pi OS or Ubuntu arm64)" ;;
    *) echo "install.sh: warning: untested architecture $arch" >&2 ;;
esac
if [ "$role" = base ] && [ "$arch" != x86_64 ] && [ "$arch" != amd64 ]; then
    die "the base station needs Spot (spottl), which has wheels for x86-64 only; use an x86-64 computer"
fi

python="${PYTHON:-python3}"
"$python" -c 'import sys; sys.exit(not ((3, 10) <= sys.version_info[:2] <= (3, 13)))' \
    || die "eventstl needs Python 3.10-3.13; set PYTHON=/path/to/python3.x"

if [ "$role" != venv ] && [ "$(id -u)" -ne 0 ]; then
    die "the $role role installs services and a udev rule: run it with sudo"
fi
identity="$robot_id"
[ "$role" = base ] && identity=base
if [ "$role" != venv ]; then
    if $open_network; then
        [ -z "$pki_dir" ] || die "--open and --pki contradict each other"
    elif [ -n "$pki_dir" ]; then
        for file in ca.pem "$identity.pem" "$identity.key"; do
            [ -f "$pki_dir/$file" ] || die "$pki_dir has no $file (make it with 'eventstl pki init' or 'eventstl pki issue')"
        done
    elif [ ! -f /etc/eventstl/pki/ca.pem ]; then
        die "give --pki DIR (the lab's certificates, see deploy/README.md) or --open for an open network"
    fi
fi

echo "== virtual environment in $prefix/venv"
mkdir -p "$prefix"
"$python" -m venv "$prefix/venv"
pip="$prefix/venv/bin/pip"
"$pip" install --quiet --upgrade pip
# spottl is a dependency only on x86-64 Linux (its only wheels), so on an aarch64 robot
# computer this installs everything `eventstl robot` needs and leaves Spot out.
"$pip" install --quiet "$source_dir"
"$prefix/venv/bin/python" -c "import piqp, zenoh, pycreate2" || die "the venv is incomplete"
command="robot"
[ "$role" = base ] && command="base"
"$prefix/venv/bin/eventstl" "$command" --help >/dev/null \
    || die "\`eventstl $command --help\` fails in $prefix/venv (see above)"
echo "   $("$prefix/venv/bin/eventstl" --version)"

[ "$role" = venv ] && exit 0

echo "== service user eventstl"
if ! id eventstl >/dev/null 2>&1; then
    useradd --system --home-dir "$prefix" --shell /usr/sbin/nologin eventstl
fi
usermod -a -G dialout eventstl
install -d -o eventstl -g eventstl "$prefix/runs"

echo "== /etc/eventstl"
install -d /etc/eventstl
if [ -n "$pki_dir" ]; then
    # Certificates are public; a key is readable by the service user only. Never the CA key.
    install -d -m 0750 -g eventstl /etc/eventstl/pki
    install -m 0644 "$pki_dir/ca.pem" "$pki_dir/$identity.pem" /etc/eventstl/pki/
    install -m 0600 -o eventstl -g eventstl "$pki_dir/$identity.key" /etc/eventstl/pki/
    if [ "$role" = base ]; then
        for certificate in "$pki_dir"/*.pem; do
            install -m 0644 "$certificate" /etc/eventstl/pki/
        done
    fi
    echo "   wrote /etc/eventstl/pki ($identity's key and certificate, the lab CA certificate)"
fi
keep_or_install() {  # keep_or_install SOURCE TARGET: never overwrite the lab's edited settings
    if [ -e "$2" ]; then
        echo "   kept $2"
    else
        install -m 0644 "$1" "$2"
        echo "   wrote $2"
    fi
}

if [ "$role" = base ]; then
    keep_or_install "$deploy_dir/zenoh-base.json5" /etc/eventstl/zenoh-base.json5
    if [ ! -e /etc/eventstl/base.env ]; then
        cat > /etc/eventstl/base.env <<EOF
# Settings of eventstl-base.service (see deploy/README.md).
EVENTSTL_MISSION=$prefix/missions/mission.yaml
EVENTSTL_FLEET=default
# TLS with client certificates (/etc/eventstl/pki), on every interface.
EVENTSTL_LISTEN=tls/0.0.0.0:7447
# Mission time 0 comes this many seconds after the start: time to restart the robots' agents.
EVENTSTL_START_DELAY=10
EOF
        echo "   wrote /etc/eventstl/base.env (set EVENTSTL_MISSION)"
    fi
    install -d -o eventstl -g eventstl "$prefix/missions"
    install -m 0644 "$deploy_dir/eventstl-base.service" /etc/systemd/system/
else
    keep_or_install "$deploy_dir/zenoh-robot.json5" /etc/eventstl/zenoh-robot.json5
    env_file="/etc/eventstl/robot-$robot_id.env"
    # An explicit --fleet-file rewrites the settings (e.g. after `eventstl calibrate`);
    # without one, settings the lab edited by hand are kept.
    if [ -e "$env_file" ] && [ -z "$fleet_file" ]; then
        echo "   kept $env_file (pass --fleet-file to rewrite it)"
    else
        [ -n "$fleet_file" ] || fleet_file="$deploy_dir/fleet.example.yaml"
        "$prefix/venv/bin/python" "$deploy_dir/fleet_env.py" "$fleet_file" "$robot_id" \
            > "$env_file.new" || { rm -f "$env_file.new"; die "no settings for $robot_id"; }
        mv "$env_file.new" "$env_file"
        echo "   wrote $env_file from $fleet_file"
    fi
    install -m 0644 "$deploy_dir/99-create2.rules" /etc/udev/rules.d/
    udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
    install -m 0644 "$deploy_dir/eventstl-robot@.service" /etc/systemd/system/
fi
unit="eventstl-base.service"
[ "$role" = robot ] && unit="eventstl-robot@.service"
dropin="/etc/systemd/system/$unit.d/open-network.conf"
if $open_network; then
    # The units are secure; this drop-in replaces their command with the plain-TCP one.
    install -d "$(dirname "$dropin")"
    install -m 0644 "$deploy_dir/open-network-$role.conf" "$dropin"
    echo "   wrote $dropin (open network)"
elif [ -e "$dropin" ]; then
    rm -f "$dropin"
    echo "   removed $dropin: back to the secure setup"
fi
sed -i "s|/opt/eventstl|$prefix|g" /etc/systemd/system/eventstl-*.service
if [ -e "$dropin" ]; then sed -i "s|/opt/eventstl|$prefix|g" "$dropin"; fi
systemctl daemon-reload

echo "== done"
if [ "$role" = base ]; then
    echo "   edit /etc/eventstl/base.env, then: systemctl enable --now eventstl-base"
else
    if $open_network; then
        echo "   edit the base address in /etc/eventstl/zenoh-robot.json5, then:"
    else
        echo "   check EVENTSTL_CONNECT (the base's tls/ address) in $env_file, then:"
    fi
    echo "   systemctl enable --now eventstl-robot@$robot_id"
fi
