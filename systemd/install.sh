#!/usr/bin/env bash
# Install midspan as a systemd service on Raspberry Pi OS (Debian bookworm).
#
#   sudo systemd/install.sh [--dry-run] [--root DIR] [--prefix DIR] [--skip-python]
#                           [--no-raspi-config] [--start]
#
# What it does, each step only if it is not already so (safe to run again):
#   1. groups i2c, dialout, gpio, midspan; system user midspan whose only
#      supplementary groups are i2c, dialout, gpio (no login shell, no sudo);
#   2. a virtual environment in PREFIX (default /opt/midspan) with midspan
#      installed from this checkout;
#   3. the unit, the udev rule for the GPIO chip / I2C / serial nodes, i2c-dev
#      loaded at boot, and /etc/midspan/midspan.toml from the example when
#      there is none (an existing configuration is never overwritten);
#   4. I2C and the UART enabled: raspi-config nonint when it is there,
#      otherwise config.txt (dtparam=i2c_arm=on, enable_uart=1) and the serial
#      console removed from cmdline.txt (it would talk over the receiver);
#   5. systemctl daemon-reload and enable (start only with --start).
# The PPS line is read with libgpiod directly, so no pps-gpio overlay is set:
# the overlay would claim the line.
#
# --dry-run prints every change it would make and changes nothing.
# --root DIR installs into a staging tree (an image being built, or a test):
#   users go into DIR/etc/passwd, raspi-config and udevadm are not run.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SRC="$(dirname "$HERE")"
ROOT=/
PREFIX=/opt/midspan
DRY=0
SKIP_PY=0
NO_RASPI=0
START=0
USER_NAME=midspan
GROUPS_NEEDED=(i2c dialout gpio)

usage() { sed -n '2,26p' "$0" | sed 's/^# \{0,1\}//'; }

while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) DRY=1 ;;
    --root) ROOT="${2:?--root needs a directory}"; shift ;;
    --root=*) ROOT="${1#--root=}" ;;
    --prefix) PREFIX="${2:?--prefix needs a directory}"; shift ;;
    --prefix=*) PREFIX="${1#--prefix=}" ;;
    --skip-python) SKIP_PY=1 ;;
    --no-raspi-config) NO_RASPI=1 ;;
    --start) START=1 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

ROOT="${ROOT%/}"
R="${ROOT}"          # prefix for paths; empty for the live system
[ "$ROOT" = "" ] && ROOT=/
LIVE=0; [ "$ROOT" = "/" ] && LIVE=1

if [ "$DRY" -eq 0 ] && [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root (sudo), or with --dry-run to see what it would do" >&2
  exit 1
fi
if [ "$LIVE" -eq 0 ] && [ ! -d "$ROOT" ]; then
  echo "install.sh: --root $ROOT is not a directory" >&2
  exit 2
fi

changed=0
say()  { printf '%s\n' "$*"; }
# Run a command that changes the system (printed; skipped in a dry run).
run() {
  changed=1
  if [ "$DRY" -eq 1 ]; then say "would run: $*"; else say "+ $*"; "$@"; fi
}

has_group() { grep -q "^$1:" "$R/etc/group" 2>/dev/null; }
has_user()  { grep -q "^$1:" "$R/etc/passwd" 2>/dev/null; }
user_groups() {  # supplementary groups of a user, sorted, comma-separated
  awk -F: -v u="$1" '{ n = split($4, m, ","); for (i = 1; i <= n; i++) if (m[i] == u) print $1 }' \
    "$R/etc/group" | sort | paste -sd, -
}
prefix_opt() { [ "$LIVE" -eq 1 ] || printf -- '--prefix\n%s\n' "$ROOT"; }

# Install a file only if its content or mode differs.
put_file() {  # src dst mode [owner:group]
  local src=$1 dst="$R$2" mode=$3 owner=${4:-}
  if [ -f "$dst" ] && cmp -s "$src" "$dst" && [ "$(stat -c %a "$dst")" = "${mode#0}" ]; then
    say "ok: $2 is up to date"; return
  fi
  run install -D -m "$mode" "$src" "$dst"
  if [ -n "$owner" ] && [ "$LIVE" -eq 1 ]; then run chown "$owner" "$dst"; fi
}

# Ensure KEY=VALUE in a config.txt-style file: replace a different value of
# KEY, append (under a marker) if absent, leave it alone if already so.
ensure_setting() {  # file key value
  local f=$1 key=$2 val=$3
  if grep -qE "^[[:space:]]*${key}=${val}[[:space:]]*$" "$f"; then
    say "ok: $key=$val already in ${f#"$R"}"; return
  fi
  if grep -qE "^[[:space:]]*${key}=" "$f"; then
    run sed -i -E "s|^[[:space:]]*${key}=.*$|${key}=${val}|" "$f"
  else
    changed=1
    if [ "$DRY" -eq 1 ]; then say "would append $key=$val to ${f#"$R"}"
    else
      # After a conditional section ([pi4], [cm4], ...) a bare line would only
      # apply to that model: our block opens with [all].
      grep -q '^# midspan' "$f" || printf '\n[all]\n# midspan (systemd/install.sh)\n' >> "$f"
      printf '%s=%s\n' "$key" "$val" >> "$f"; say "+ appended $key=$val to ${f#"$R"}"
    fi
  fi
}

say "midspan install: root=$ROOT prefix=$PREFIX$([ "$DRY" -eq 1 ] && echo ' (dry run: nothing is changed)')"

# ---- 1. groups and user ------------------------------------------------------
for g in "${GROUPS_NEEDED[@]}" "$USER_NAME"; do
  if has_group "$g"; then say "ok: group $g exists"
  else
    # shellcheck disable=SC2046
    run groupadd --system $(prefix_opt) "$g"
  fi
done
want_groups="$(printf '%s\n' "${GROUPS_NEEDED[@]}" | sort | paste -sd, -)"
if has_user "$USER_NAME"; then
  say "ok: user $USER_NAME exists"
else
  # shellcheck disable=SC2046
  run useradd --system $(prefix_opt) --gid "$USER_NAME" --no-create-home \
    --home-dir /var/lib/midspan --shell /usr/sbin/nologin \
    --comment "midspan acquisition service" "$USER_NAME"
fi
have_groups="$(user_groups "$USER_NAME" 2>/dev/null || true)"
if [ "$have_groups" = "$want_groups" ]; then
  say "ok: $USER_NAME is in exactly $want_groups"
else
  # -G sets the whole list: the user ends in these groups and no others.
  # shellcheck disable=SC2046
  run usermod $(prefix_opt) -G "$want_groups" "$USER_NAME"
fi

# ---- 2. the program ----------------------------------------------------------
if [ "$SKIP_PY" -eq 1 ]; then
  say "skip: python environment (--skip-python)"
else
  if [ "$LIVE" -eq 1 ] && ! python3 -c 'import ensurepip, venv' >/dev/null 2>&1; then
    run apt-get install -y python3-venv  # Debian splits venv/ensurepip out of python3
  fi
  if [ -x "$R$PREFIX/bin/python" ]; then say "ok: virtual environment $PREFIX exists"
  else run python3 -m venv "$R$PREFIX"; fi
  run "$R$PREFIX/bin/pip" install -q --upgrade "$SRC"
fi

# ---- 3. files ----------------------------------------------------------------
put_file "$HERE/midspan.service" /etc/systemd/system/midspan.service 0644
put_file "$HERE/99-midspan-gpio.rules" /etc/udev/rules.d/99-midspan-gpio.rules 0644
tmp_mod="$(mktemp)"; trap 'rm -f "$tmp_mod"' EXIT
printf '# midspan: /dev/i2c-N for the accelerometer\ni2c-dev\n' > "$tmp_mod"
put_file "$tmp_mod" /etc/modules-load.d/midspan.conf 0644
if [ -e "$R/etc/midspan/midspan.toml" ]; then
  say "ok: /etc/midspan/midspan.toml exists (kept as it is)"
else
  # 0640 root:midspan: it may hold the NTRIP password.
  put_file "$SRC/examples/midspan.toml" /etc/midspan/midspan.toml 0640 root:"$USER_NAME"
fi

# ---- 4. I2C and UART -----------------------------------------------------------
boot_files() {  # edit config.txt / cmdline.txt directly: $1 = "i2c uart" or "uart"
  local cfg="" c
  for c in "$R/boot/firmware/config.txt" "$R/boot/config.txt"; do
    [ -f "$c" ] && { cfg=$c; break; }
  done
  if [ -z "$cfg" ]; then
    say "warning: no /boot/firmware/config.txt: not a Raspberry Pi boot partition;" \
        "enable I2C and the UART for the receiver yourself"
    return
  fi
  case " $1 " in *" i2c "*)
    ensure_setting "$cfg" dtparam=i2c_arm on
    # 400 kHz (the Pi's own default is 100 kHz, too slow to drain 1 kHz of samples);
    # a faster clock set by hand (4 kHz needs 1 MHz) is kept. accel.i2c_clock_hz must match.
    grep -qE '^[[:space:]]*dtparam=i2c_arm_baudrate=' "$cfg" ||
      ensure_setting "$cfg" dtparam=i2c_arm_baudrate 400000 ;;
  esac
  ensure_setting "$cfg" enable_uart 1
  local cmdline
  cmdline="$(dirname "$cfg")/cmdline.txt"
  if [ -f "$cmdline" ] && grep -qE 'console=(serial0|ttyAMA0|ttyS0),[0-9]+' "$cmdline"; then
    run sed -i -E -e 's/[[:space:]]*console=(serial0|ttyAMA0|ttyS0),[0-9]+//g' -e 's/^[[:space:]]+//' "$cmdline"
  else
    say "ok: no serial console on the kernel command line"
  fi
}
if [ "$LIVE" -eq 1 ] && [ "$NO_RASPI" -eq 0 ] && command -v raspi-config >/dev/null 2>&1; then
  # raspi-config nonint: 0 means "enabled"/"enable".
  if [ "$(raspi-config nonint get_i2c)" = "0" ]; then say "ok: I2C enabled"
  else run raspi-config nonint do_i2c 0; fi
  if grep -q 'do_serial_hw' "$(command -v raspi-config)"; then
    # serial hardware on, login console on it off (it would talk over the receiver)
    if [ "$(raspi-config nonint get_serial_hw)" = "0" ]; then say "ok: UART enabled"
    else run raspi-config nonint do_serial_hw 0; fi
    if [ "$(raspi-config nonint get_serial_cons)" = "1" ]; then say "ok: no serial console"
    else run raspi-config nonint do_serial_cons 1; fi
  else
    boot_files uart  # an older raspi-config: do_serial cannot split console and hardware
  fi
else
  boot_files "i2c uart"
fi

# ---- 5. systemd ----------------------------------------------------------------
if [ "$LIVE" -eq 1 ]; then
  run systemctl daemon-reload
  if systemctl is-enabled --quiet midspan.service 2>/dev/null; then say "ok: midspan.service enabled"
  else run systemctl enable midspan.service; fi
  if command -v udevadm >/dev/null 2>&1; then
    run udevadm control --reload
    run udevadm trigger --subsystem-match=gpio --subsystem-match=i2c-dev --subsystem-match=tty
  fi
  if [ "$START" -eq 1 ]; then run systemctl restart midspan.service; fi
else
  if [ -L "$R/etc/systemd/system/multi-user.target.wants/midspan.service" ]; then
    say "ok: midspan.service enabled in $ROOT"
  else
    run systemctl --root="$ROOT" enable midspan.service
  fi
fi

if [ "$changed" -eq 0 ]; then
  say "midspan install: nothing to do, everything already in place"
elif [ "$DRY" -eq 1 ]; then
  say "midspan install: dry run done; run without --dry-run to apply"
else
  say "midspan install: done. A reboot applies I2C/UART changes; then: systemctl status midspan"
fi
