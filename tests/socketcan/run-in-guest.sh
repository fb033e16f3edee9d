#!/usr/bin/env bash
# tests/socketcan/run-in-guest.sh [PYTEST ARGS...]
#
# Runs the `socketcan`-marked tests on a real vcan0 inside the throw-away QEMU guest of
# ../shared/tools/vcan-vm (for hosts whose kernel has no SocketCAN), in ONE guest session, and fails
# loudly unless they all ran and passed:
#   * the vcan-vm tools are installed first if missing (Debian packages only, needs root);
#   * numba kernels are compiled on the host first, for a CPU model both sides share
#     (NUMBA_CPU_NAME=generic), so the guest loads them from the on-disk cache instead of
#     compiling under emulation;
#   * inside, HAPTICS_SOCKETCAN_REQUIRED=1 turns "no vcan0" into an error instead of a skip;
#   * exit status 125 (guest never reported one) prints the guest console log (run-in-vcan-vm.sh).
# Knobs: VCANVM_DIR (where run-in-vcan-vm.sh is), VCANVM_TIMEOUT (default 1200 s),
# PYTHON (default <repo>/.venv/bin/python, called directly: a shim costs seconds in the guest).
set -uo pipefail
cd "$(dirname "$0")/../.."
REPO=$PWD
PY=${PYTHON:-$REPO/.venv/bin/python}
fail() { echo "socketcan guest: FAIL: $*" >&2; exit 1; }
[ -x "$PY" ] || fail "no Python at $PY (make the venv first, or set PYTHON)"

VM=${VCANVM_DIR:-}
if [ -z "$VM" ]; then
    for d in "$REPO/../shared/tools/vcan-vm" /work/shared/tools/vcan-vm; do
        [ -x "$d/run-in-vcan-vm.sh" ] && { VM=$d; break; }
    done
fi
[ -n "$VM" ] && [ -x "$VM/run-in-vcan-vm.sh" ] || fail "vcan-vm tools not found (set VCANVM_DIR)"

t0=$(date +%s)
CACHE=${VCANVM_CACHE:-${TMPDIR:-/tmp}/vcanvm-cache}
if ! command -v qemu-system-x86_64 >/dev/null || ! ls "$CACHE"/kroot/lib/modules/*/kernel/drivers/net/can/vcan.ko* >/dev/null 2>&1; then
    echo "socketcan guest: installing the vcan-vm tools (Debian packages: qemu-system-x86 busybox-static kmod + kernel)"
    { apt-get update -qq && "$VM/setup-vcan-vm.sh"; } > "${TMPDIR:-/tmp}/vcanvm-setup.log" 2>&1 \
        || { cat "${TMPDIR:-/tmp}/vcanvm-setup.log" >&2; fail "setup-vcan-vm.sh failed"; }
fi
t1=$(date +%s)

export NUMBA_CPU_NAME=generic  # host and guest then share one cache entry per kernel
"$PY" -m tools.cli.warmup || fail "numba warm-up on the host failed"
t2=$(date +%s)

# Collect on the host (fast) which files hold marked tests; the guest then imports only those
# (collecting the whole suite under emulation alone costs about a minute).
mapfile -t FILES < <("$PY" -m pytest -q --co -p no:cacheprovider -m socketcan "$@" 2>/dev/null \
    | sed -n 's/::.*//p' | sort -u)
[ "${#FILES[@]}" -gt 0 ] || fail "no socketcan-marked tests were collected on the host"
t2=$(date +%s)

OUT=$(mktemp "${TMPDIR:-/tmp}/socketcan-guest.XXXXXX")
trap 'rm -f "$OUT"' EXIT
CMD=$(printf '%q ' "$PY" -m pytest -q -p no:cacheprovider --durations=5 -m socketcan "$@" "${FILES[@]}")
echo "socketcan guest: $CMD"
HAPTICS_SOCKETCAN_REQUIRED=1 VCANVM_VERBOSE=1 VCANVM_TIMEOUT=${VCANVM_TIMEOUT:-1200} \
    "$VM/run-in-vcan-vm.sh" "$CMD" 2>&1 | tee "$OUT"
rc=${PIPESTATUS[0]}
t3=$(date +%s)
echo "socketcan guest: setup $((t1 - t0)) s, host warm-up + collection $((t2 - t1)) s, guest run $((t3 - t2)) s (exit status $rc)"

[ "$rc" = 125 ] && fail "the guest did not boot or never reported a status (console log above)"
[ "$rc" = 0 ] || fail "socketcan tests failed inside the guest (exit status $rc; output and console log above)"
summary=$(grep -E '^[0-9]+ (passed|failed|skipped|error)' "$OUT" | tail -1)
passed=$(sed -nE 's/^([0-9]+) passed.*/\1/p' <<<"$summary")
[ -n "$passed" ] && [ "$passed" -gt 0 ] || fail "no socketcan test passed inside the guest: '${summary:-no summary}'"
grep -qE '[0-9]+ (skipped|xfailed|xpassed)' <<<"$summary" && fail "some socketcan tests did not run: '$summary'"
echo "socketcan guest: OK, $passed socketcan tests passed on vcan0"
