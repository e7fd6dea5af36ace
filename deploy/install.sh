#!/usr/bin/env bash
# Install palanquin on a robot's onboard PC, the camera PC or a lab router PC.
#
#   sudo deploy/install.sh [--robot ID] [options]
#
# What it does, each step only when needed (running it again changes nothing):
#   1. creates the service user `palanquin` (system user, no login, home /var/lib/palanquin);
#   2. creates a virtual environment /opt/palanquin/venv and installs this checkout into it
#      (again only when the source changed: a hash of it is kept in /opt/palanquin/source.sha256);
#   3. installs the systemd units into /etc/systemd/system (replaced when they differ: local
#      changes belong in drop-ins, `systemctl edit palanquin-agent@r1`), then daemon-reload;
#   4. installs reference copies of the example configuration into /opt/palanquin/share
#      (always current) and, only where nothing exists yet, /etc/palanquin/fleet.yaml and
#      /etc/palanquin/zenoh/* (edited files are never overwritten);
#   5. prints the `systemctl enable --now` lines for this machine.
#
# Options:
#   --prefix DIR      install into the tree DIR instead of / (testing, images): no user is created,
#                     no systemctl is run; paths inside the units and the virtual environment's
#                     scripts stay /opt/palanquin, /etc/palanquin (the tree runs mounted there)
#   --dry-run         print what would be done and change nothing
#   --robot ID        this machine is robot ID (default: the host name, if the fleet file has it)
#   --source DIR      the checkout to install (default: the one this script is in)
#   --python PY       interpreter for the virtual environment (default: python3, >= 3.10)
#   --pip-args ARGS   extra pip arguments, e.g. "--no-index --find-links /media/usb/wheels"
#   --skip-pip        create the virtual environment but do not install the project into it
set -euo pipefail

PREFIX=/
DRY_RUN=0
ROBOT=""
SOURCE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON=python3
PIP_ARGS=""
SKIP_PIP=0

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'; }

while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) PREFIX="${2:?--prefix needs a directory}"; shift 2 ;;
    --dry-run) DRY_RUN=1; shift ;;
    --robot) ROBOT="${2:?--robot needs an id}"; shift 2 ;;
    --source) SOURCE="${2:?--source needs a directory}"; shift 2 ;;
    --python) PYTHON="${2:?--python needs an interpreter}"; shift 2 ;;
    --pip-args) PIP_ARGS="${2?--pip-args needs a value}"; shift 2 ;;
    --skip-pip) SKIP_PIP=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

if [ ! -f "$SOURCE/pyproject.toml" ] || [ ! -d "$SOURCE/deploy" ]; then
  echo "install.sh: $SOURCE is not a palanquin checkout (no pyproject.toml and deploy/)" >&2
  exit 2
fi
if [ "$PREFIX" != / ]; then
  [ "$DRY_RUN" = 1 ] || mkdir -p "$PREFIX"
  PREFIX="$(cd "$PREFIX" 2>/dev/null && pwd || echo "$PREFIX")"
fi
ROOT="${PREFIX%/}"          # '' for /, so "$ROOT/etc" is /etc
STAGING=0; [ -n "$ROOT" ] && STAGING=1

OPT="$ROOT/opt/palanquin"
VENV="$OPT/venv"
SHARE="$OPT/share"
ETC="$ROOT/etc/palanquin"
UNITDIR="$ROOT/etc/systemd/system"
DEPLOY="$SOURCE/deploy"
UNITS=(palanquin-agent@.service palanquin-driver@.service palanquin-localization.service palanquin-router.service)
ZENOH_FILES=(robot-peer.json5 robot-client.json5 router.json5 router-secure.json5 robot-client-secure.json5)

CHANGED=0
say() { printf '%-18s %s\n' "$1" "$2"; }
# do_ CMD...: run a changing command, or print it under --dry-run.
do_() { if [ "$DRY_RUN" = 1 ]; then say "" "\$ $*"; else "$@"; fi; }
changed() {
  CHANGED=$((CHANGED + 1))
  if [ "$DRY_RUN" = 1 ]; then say "would be $1" "$2"; else say "$1" "$2"; fi
}

# install_file SRC DST MODE: DST becomes a copy of SRC (replaced when it differs).
install_file() {
  local src="$1" dst="$2" mode="$3"
  if [ -f "$dst" ] && cmp -s "$src" "$dst"; then
    if [ "$(stat -c %a "$dst")" != "${mode#0}" ]; then do_ chmod "$mode" "$dst"; changed "mode" "$dst"; fi
    return 0
  fi
  local what=installed; [ -e "$dst" ] && what=updated
  do_ install -D -m "$mode" "$src" "$dst"
  changed "$what" "$dst"
}

# install_config SRC DST MODE: like install_file, but an existing DST (possibly edited) is kept.
install_config() {
  local src="$1" dst="$2" mode="$3"
  if [ -e "$dst" ]; then
    cmp -s "$src" "$dst" || say "kept" "$dst (edited; the current example is in $SHARE)"
    return 0
  fi
  do_ install -D -m "$mode" "$src" "$dst"
  changed "installed" "$dst"
  if [ "$STAGING" = 0 ] && [ "$DRY_RUN" = 0 ] && [ "$mode" = 0640 ]; then chgrp palanquin "$dst"; fi
}

ensure_dir() {
  local dir="$1" mode="$2"
  if [ ! -d "$dir" ]; then do_ install -d -m "$mode" "$dir"; changed "created" "$dir/"; fi
}

echo "palanquin install: source $SOURCE -> ${PREFIX}$( [ "$DRY_RUN" = 1 ] && echo ' (dry run)')"

# 1. Service user.
if [ "$STAGING" = 1 ]; then
  say "skipped" "service user palanquin (--prefix: not touching this machine's users)"
elif getent passwd palanquin >/dev/null; then
  :
else
  do_ useradd --system --user-group --home-dir /var/lib/palanquin --no-create-home \
    --shell /usr/sbin/nologin --comment "palanquin services" palanquin
  changed "created" "user palanquin"
fi

# 2. Virtual environment and the project.
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 10))' \
    || { echo "install.sh: $PYTHON is older than Python 3.10" >&2; exit 2; }
  if [ "$SKIP_PIP" = 1 ]; then do_ "$PYTHON" -m venv --without-pip "$VENV"; else do_ "$PYTHON" -m venv "$VENV"; fi
  changed "created" "$VENV (virtual environment)"
fi
if [ "$SKIP_PIP" = 1 ]; then
  say "skipped" "installing the project into $VENV (--skip-pip)"
else
  # The source hash: every file that ends up in the installed package.
  HASH="$(cd "$SOURCE" && { find pyproject.toml palanquin agent sim localization robotino_driver \
    -type f \( -name '*.py' -o -name '*.yaml' -o -name '*.toml' \) 2>/dev/null || true; } \
    | LC_ALL=C sort | xargs -r sha256sum | sha256sum | cut -d' ' -f1)"
  if [ -f "$OPT/source.sha256" ] && [ "$(cat "$OPT/source.sha256")" = "$HASH" ]; then
    :
  else
    # shellcheck disable=SC2086  # PIP_ARGS is a list of words on purpose
    do_ "$VENV/bin/python" -m pip install --quiet $PIP_ARGS "$SOURCE"
    if [ "$DRY_RUN" = 0 ]; then echo "$HASH" > "$OPT/source.sha256"; fi
    changed "installed" "palanquin from $SOURCE into $VENV"
  fi
fi
# A staging tree is run at /opt/palanquin (an image, a container, the lab rehearsal): the scripts
# pip wrote name the interpreter by the staging path; name it by the path the units run.
if [ "$STAGING" = 1 ] && [ "$DRY_RUN" = 0 ] && [ -d "$VENV/bin" ]; then
  for f in "$VENV"/bin/*; do
    if [ -f "$f" ] && [ ! -L "$f" ] && grep -q "$VENV" "$f" 2>/dev/null; then
      sed -i "s|$VENV|/opt/palanquin/venv|g" "$f"
    fi
  done
fi

# 3. Units.
ensure_dir "$UNITDIR" 0755
before=$CHANGED
for unit in "${UNITS[@]}"; do
  install_file "$DEPLOY/$unit" "$UNITDIR/$unit" 0644
done
UNITS_CHANGED=$((CHANGED - before))
# Units changed on a live system: tell systemd.
if [ "$UNITS_CHANGED" -gt 0 ] && [ "$STAGING" = 0 ] && [ -d /run/systemd/system ]; then
  do_ systemctl daemon-reload
fi

# 4. Configuration: reference copies (always current), then /etc (never overwritten).
ensure_dir "$SHARE" 0755
install_file "$DEPLOY/fleet.example.yaml" "$SHARE/fleet.example.yaml" 0644
install_file "$SOURCE/docs/deploy.md" "$SHARE/deploy.md" 0644
for f in "${ZENOH_FILES[@]}" users.example.txt; do
  install_file "$DEPLOY/zenoh/$f" "$SHARE/zenoh/$f" 0644
done
ensure_dir "$ETC" 0750
ensure_dir "$ETC/zenoh" 0750
if [ "$STAGING" = 0 ] && [ "$DRY_RUN" = 0 ]; then chgrp palanquin "$ETC" "$ETC/zenoh"; fi
install_config "$DEPLOY/fleet.example.yaml" "$ETC/fleet.yaml" 0644
for f in "${ZENOH_FILES[@]}"; do
  case "$f" in *secure*) mode=0640 ;; *) mode=0644 ;; esac  # secure files hold passwords
  install_config "$DEPLOY/zenoh/$f" "$ETC/zenoh/$f" "$mode"
done
install_config "$DEPLOY/zenoh/users.example.txt" "$ETC/zenoh/users.txt" 0640

# 5. What to enable here.
FLEET_FILE="$ETC/fleet.yaml"; [ -f "$FLEET_FILE" ] || FLEET_FILE="$DEPLOY/fleet.example.yaml"
if [ -z "$ROBOT" ]; then
  host="$(hostname -s 2>/dev/null || hostname)"
  if grep -Eq "id: *$host([ ,}]|$)" "$FLEET_FILE"; then ROBOT="$host"; fi
fi
echo
if [ "$CHANGED" = 0 ]; then
  echo "Nothing changed: this machine was already up to date."
elif [ "$DRY_RUN" = 1 ]; then
  echo "$CHANGED change(s) would be made (dry run: nothing was changed)."
else
  echo "$CHANGED change(s)."
fi
echo
if [ -n "$ROBOT" ]; then
  echo "This is robot $ROBOT. Start its services, then check the formation from here:"
  echo "  sudo systemctl enable --now palanquin-driver@$ROBOT palanquin-agent@$ROBOT"
  echo "  /opt/palanquin/venv/bin/palanquin doctor --config /etc/palanquin/fleet.yaml --robot $ROBOT"
else
  echo "No robot id (give --robot ID, or name the host like a robot of /etc/palanquin/fleet.yaml)."
  echo "On a robot:      sudo systemctl enable --now palanquin-driver@<ID> palanquin-agent@<ID>"
  echo "On the camera PC: sudo systemctl enable --now palanquin-router palanquin-localization"
  echo "On a lab router:  sudo systemctl enable --now palanquin-router"
fi
