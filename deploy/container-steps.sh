#!/usr/bin/env bash
# Rehearses deploy/Dockerfile without a Docker engine: the same steps in a plain shell.
#
#   deploy/container-steps.sh [--bin PATH] [--port N] [--tokens FILE] [--timeout SECS] [--keep]
#
#   1. builder stage: `cargo build --release --locked --bin mmvi` from the repository root
#      (reusing target/); `--bin PATH` skips the build and uses PATH instead;
#   2. runtime stage: checks the packages the Dockerfile apt-installs; installs the missing ones
#      with apt-get only when running as root, otherwise stops with the command to run;
#   3. a staging root in a temporary folder mirroring the image: $STAGE/usr/local/bin/mmvi,
#      $STAGE/var/lib/mmvi/data, and the tokens secret where compose mounts it
#      ($STAGE/run/secrets/mmvi_tokens, from --tokens, default deploy/tokens.example.toml);
#   4. the image's ENV (paths moved under $STAGE, the listen port replaced by --port) plus
#      compose's MMVI_TOKENS: the image itself listens on 0.0.0.0, which `mmvi serve` refuses
#      without a tokens file, so it is started the way compose and Kubernetes start it;
#   5. the image's USER 10001:10001 when running as root (setpriv), else the current user;
#   6. the ENTRYPOINT `mmvi serve` in the background, the HEALTHCHECK's curl command polled
#      until it succeeds (printing the health JSON), a check that the API wants the token and
#      /api/health does not, then SIGTERM and a check that the server exits with status 0.
#
# The server and the staging folder are removed on every exit path. Exit status 0 only when
# every step passed.
set -euo pipefail

# ---- what deploy/Dockerfile says (tests/tests/deploy_manifests.rs keeps these in step) ------
BUILD_CMD=(cargo build --release --locked --bin mmvi)
BUILD_OUTPUT=target/release/mmvi
RUNTIME_PACKAGES=(libvulkan1 mesa-vulkan-drivers ca-certificates curl)
IMAGE_ENV=(
  NVIDIA_VISIBLE_DEVICES=all
  NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility
  MMVI_LISTEN=0.0.0.0:8080
  MMVI_DATA_DIR=/var/lib/mmvi/data
  RUST_LOG=info
)
IMAGE_USER=10001:10001
IMAGE_HOME=/var/lib/mmvi
ENTRYPOINT=(/usr/local/bin/mmvi serve)
HEALTHCHECK_CMD='curl -fsS http://127.0.0.1:8080/api/health'
HEALTHCHECK_TIMEOUT_SECS=3
# ---- what deploy/compose.yaml adds: the tokens secret ------------------------------------------
COMPOSE_ENV=(MMVI_TOKENS=/run/secrets/mmvi_tokens)

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

usage() {
  sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed -e '$d' -e 's/^# \{0,1\}//'
}

die() {
  echo "container-steps: error: $*" >&2
  exit 1
}

BIN=""
PORT=8080
TOKENS="$ROOT/deploy/tokens.example.toml"
TIMEOUT=90
KEEP=0
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) [ $# -ge 2 ] || die "--bin needs a path"; BIN=$2; shift 2 ;;
    --port) [ $# -ge 2 ] || die "--port needs a number"; PORT=$2; shift 2 ;;
    --tokens) [ $# -ge 2 ] || die "--tokens needs a file"; TOKENS=$2; shift 2 ;;
    --timeout) [ $# -ge 2 ] || die "--timeout needs seconds"; TIMEOUT=$2; shift 2 ;;
    --keep) KEEP=1; shift ;;
    -h | --help) usage; exit 0 ;;
    *) die "unknown argument \`$1\` (see --help)" ;;
  esac
done
[[ "$PORT" =~ ^[0-9]+$ ]] && [ "$PORT" -ge 1 ] && [ "$PORT" -le 65535 ] ||
  die "--port must be a number in 1..65535, not \`$PORT\`"
[[ "$TIMEOUT" =~ ^[0-9]+$ ]] && [ "$TIMEOUT" -ge 1 ] || die "--timeout must be a positive number of seconds"
[ -f "$TOKENS" ] && [ -r "$TOKENS" ] || die "tokens file $TOKENS is not a readable file"

STAGE=""
SERVER_PID=""
WATCHDOG_PID=""
# Running and not a zombie (kill -0 succeeds on an exited child not yet waited for).
alive() {
  local st
  [ -n "$1" ] && st=$(ps -o stat= -p "$1" 2>/dev/null) && [ -n "$st" ] && [ "${st:0:1}" != Z ]
}
cleanup() {
  local rc=$?
  if alive "$SERVER_PID"; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    for _ in $(seq 50); do alive "$SERVER_PID" || break; sleep 0.1; done
    alive "$SERVER_PID" && kill -KILL "$SERVER_PID" 2>/dev/null || true
  fi
  [ -n "$WATCHDOG_PID" ] && kill "$WATCHDOG_PID" 2>/dev/null || true
  if [ -n "$STAGE" ]; then
    if [ "$KEEP" = 1 ]; then echo "kept the staging root $STAGE"; else rm -rf "$STAGE"; fi
  fi
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

step() { printf '\n== %s\n' "$*"; }

# ---- 1. builder stage ------------------------------------------------------------------------
step "builder: ${BUILD_CMD[*]}"
if [ -n "$BIN" ]; then
  [ -f "$BIN" ] && [ -x "$BIN" ] || die "--bin $BIN is not an executable file"
  BIN=$(cd "$(dirname "$BIN")" && pwd)/$(basename "$BIN")
  echo "skipped: --bin $BIN"
else
  command -v cargo >/dev/null || die "cargo is not on PATH (the builder stage needs Rust; or pass --bin PATH)"
  (cd "$ROOT" && "${BUILD_CMD[@]}")
  BIN="$ROOT/$BUILD_OUTPUT"
  [ -x "$BIN" ] || die "the build did not produce $BIN"
fi

# ---- 2. runtime stage: packages --------------------------------------------------------------
step "runtime: packages ${RUNTIME_PACKAGES[*]}"
command -v dpkg-query >/dev/null ||
  die "dpkg-query not found: not a Debian-like system, cannot check ${RUNTIME_PACKAGES[*]}"
missing=()
for p in "${RUNTIME_PACKAGES[@]}"; do
  if [ "$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null)" = "install ok installed" ]; then
    echo "present: $p"
  else
    missing+=("$p")
  fi
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing: ${missing[*]}"
    apt-get update
    apt-get install -y --no-install-recommends "${missing[@]}"
  else
    die "missing packages: ${missing[*]}; install them first: sudo apt-get install -y --no-install-recommends ${missing[*]}"
  fi
fi

# ---- 3. the image's file system --------------------------------------------------------------
step "staging root (the image's files)"
STAGE=$(mktemp -d "${TMPDIR:-/tmp}/mmvi-stage.XXXXXX")
chmod 0755 "$STAGE"
mkdir -p "$STAGE/usr/local/bin" "$STAGE$IMAGE_HOME/data" "$STAGE/run/secrets"
install -m 0755 "$BIN" "$STAGE${ENTRYPOINT[0]}"
install -m 0444 "$TOKENS" "$STAGE/run/secrets/mmvi_tokens"
echo "STAGE=$STAGE"
echo "  ${ENTRYPOINT[0]}  <- $BIN"
echo "  $IMAGE_HOME/data  (the VOLUME, empty)"
echo "  /run/secrets/mmvi_tokens  <- $TOKENS"

# ---- 4. environment: the image's ENV and compose's additions -----------------------------------
step "environment (Dockerfile ENV + compose MMVI_TOKENS; paths under \$STAGE)"
run_env=("PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" "HOME=$STAGE$IMAGE_HOME")
for e in "${IMAGE_ENV[@]}" "${COMPOSE_ENV[@]}"; do
  key=${e%%=*}
  val=${e#*=}
  case "$val" in /*) val="$STAGE$val" ;; esac
  [ "$key" = MMVI_LISTEN ] && val="${val%:*}:$PORT"
  run_env+=("$key=$val")
done
# This machine's adapter choice, when set (a container on a GPU host needs none of these).
for key in MMVI_ADAPTER MMVI_GPU_TIMEOUT_SECS MMVI_GPU_MEMORY_MB VK_ICD_FILENAMES; do
  [ -n "${!key:-}" ] && run_env+=("$key=${!key}")
done
printf '  %s\n' "${run_env[@]}"

# The health check must reach this server, not one already on the port.
if (exec 3<>"/dev/tcp/127.0.0.1/$PORT") 2>/dev/null; then
  die "port $PORT already accepts connections: stop that server or pass --port N"
fi

# ---- 5. user ---------------------------------------------------------------------------------
step "user"
run_as=()
if [ "$(id -u)" = 0 ]; then
  if command -v setpriv >/dev/null; then
    chown -R "$IMAGE_USER" "$STAGE$IMAGE_HOME"
    run_as=(setpriv --reuid="${IMAGE_USER%:*}" --regid="${IMAGE_USER#*:}" --clear-groups --no-new-privs --)
    echo "running as root: mmvi runs as the image's USER $IMAGE_USER (setpriv, no new privileges)"
  else
    echo "running as root without setpriv (util-linux): mmvi runs as root, unlike the image"
  fi
else
  echo "not root: mmvi runs as the current user $(id -un) (uid $(id -u)), not the image's $IMAGE_USER"
fi

# ---- 6. ENTRYPOINT, HEALTHCHECK, SIGTERM -------------------------------------------------------
step "entrypoint: ${ENTRYPOINT[*]}"
LOG="$STAGE/serve.log"
"${run_as[@]}" env -i "${run_env[@]}" "$STAGE${ENTRYPOINT[0]}" "${ENTRYPOINT[@]:1}" >"$LOG" 2>&1 &
SERVER_PID=$!
echo "pid $SERVER_PID, log $LOG"

health_cmd=${HEALTHCHECK_CMD/:8080\//:$PORT/}
step "healthcheck: $health_cmd (every second, up to ${TIMEOUT}s)"
deadline=$((SECONDS + TIMEOUT))
health=""
while :; do
  if ! alive "$SERVER_PID"; then
    rc=0
    wait "$SERVER_PID" || rc=$?
    SERVER_PID=""
    echo "mmvi serve exited with status $rc before answering; its output:" >&2
    sed -e 's/\x1b\[[0-9;]*m//g' -e 's/^/  | /' "$LOG" >&2
    exit 1
  fi
  # shellcheck disable=SC2086 # the command is split into words like the HEALTHCHECK's CMD
  if health=$(timeout "$HEALTHCHECK_TIMEOUT_SECS" $health_cmd 2>/dev/null); then
    break
  fi
  if [ "$SECONDS" -ge "$deadline" ]; then
    echo "no healthy answer within ${TIMEOUT}s; mmvi's output:" >&2
    sed -e 's/\x1b\[[0-9;]*m//g' -e 's/^/  | /' "$LOG" >&2
    exit 1
  fi
  sleep 1
done
grep -m1 'listening on' "$LOG" || true
echo "server process: uid $(ps -o uid= -p "$SERVER_PID" | tr -d ' '), gid $(ps -o gid= -p "$SERVER_PID" | tr -d ' ')"
echo "health: $health"
case "$health" in *'"status":"ok"'*) ;; *) die "the health answer does not say \"status\":\"ok\"" ;; esac

step "tokens: /api/volumes without and with the secret's first token"
base="http://127.0.0.1:$PORT"
code=$(curl -s -o /dev/null -w '%{http_code}' "$base/api/volumes") || true
echo "without a token: $code"
[ "$code" = 401 ] || die "/api/volumes without a token answered $code, not 401: the tokens secret is not in force"
token=$(sed -n 's/^[[:space:]]*token[[:space:]]*=[[:space:]]*"\(.*\)"[[:space:]]*$/\1/p' "$TOKENS" | head -n1)
if [ -n "$token" ]; then
  code=$(curl -s -o /dev/null -w '%{http_code}' -H "Authorization: Bearer $token" "$base/api/volumes") || true
  echo "with the first token: $code"
  [ "$code" = 200 ] || die "/api/volumes with the first token of $TOKENS answered $code, not 200"
fi

step "stop: SIGTERM, the server must exit with status 0"
kill -TERM "$SERVER_PID"
(sleep 30 && kill -KILL "$SERVER_PID" 2>/dev/null) &
WATCHDOG_PID=$!
rc=0
wait "$SERVER_PID" || rc=$?
SERVER_PID=""
kill "$WATCHDOG_PID" 2>/dev/null || true
wait "$WATCHDOG_PID" 2>/dev/null || true
WATCHDOG_PID=""
echo "mmvi's log (last lines):"
tail -n 6 "$LOG" | sed -e 's/\x1b\[[0-9;]*m//g' -e 's/^/  | /'
[ "$rc" = 0 ] || die "mmvi serve exited with status $rc after SIGTERM (137: killed after 30 s)"
echo "exit status 0"
echo
echo "container-steps: OK"
