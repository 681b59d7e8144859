#!/usr/bin/env bash
# Run the SocketCAN test tier (`pytest -m vcan tests/vcan`) against a real vcan0.
#
# Where the host already has vcan0 (`ip link show vcan0` works) the tests run directly.
# Otherwise a throwaway VM (virtme-ng + QEMU, software emulation, a stock Debian kernel
# from /boot) is booted with the project tree and a results folder writable, vcan0 is
# brought up inside it and the tests run there with the project's venv Python.
#
# The verdict is read from the junit XML on the host. The last line printed is
#   vcan0: N passed, M failed           (errors count as failed)
# or, when the VM cannot boot at all and QUADGW_VCAN_OPTIONAL=1,
#   vcan0: skipped (<reason>)
# or, when there is no verdict at all,
#   vcan0: error (<reason>)
#
# Exit status: 0 all passed (or skipped as optional), 1 test failures or zero tests ran,
# 2 no usable junit XML, 3 the VM could not be booted / vcan0 could not be set up.
#
# Usage: bash tests/vcan/run_in_vm.sh [extra pytest args]
# Environment:
#   VENV                  project venv (default .venv, relative to the project root)
#   QUADGW_VCAN_OPTIONAL  1: a VM that cannot boot is a skip (exit 0), not a failure
#   QUADGW_VCAN_RESULTS   results folder (default out/vcan)
#   QUADGW_VCAN_TIMEOUT   seconds for the whole VM run (default 3600)
#   QUADGW_VCAN_KERNEL    kernel image to boot (default: newest /boot/vmlinuz-* with vcan)
#   QUADGW_VCAN_CPUS, QUADGW_VCAN_MEMORY   guest size (default 2, 2G)
#   QUADGW_VCAN_KVM       1: use KVM (default: software emulation; nested KVM hangs)
#   QUADGW_VCAN_FORCE_VM  1: use the VM even if the host has vcan0
#   QUADGW_VCAN_NO_INSTALL 1: do not apt-get / pip install anything
#   QUADGW_VCAN_VERBOSE   1: show the guest's kernel console (vng --verbose)
#   QUADGW_VCAN_NO_WARM   1: do not compile the NMPC into the guest's CasADi cache first
#   QUADGW_VCAN_NICE      niceness of the VM (default -10 as root, else 0)
#   QUADGW_VCAN_TIME_SCALE, QUADGW_VCAN_SCALES   the closed-loop tests' time scale (default
#                         auto: the smallest of 1,2,5,10,20,40 that keeps the deadlines)
#   QUADGW_VCAN_GATEWAY_CONFIG  a gateway YAML the bench's daemons start from (default:
#                         the packaged defaults; controller.kind is set by the tests)
set -euo pipefail
exec 2>&1 # one stream: the summary line is then really the last line of the output

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(cd "$script_dir/../.." && pwd)
cd "$root"

venv=${VENV:-.venv}
[[ $venv == /* ]] || venv=$root/$venv
py=$venv/bin/python
results=${QUADGW_VCAN_RESULTS:-out/vcan}
[[ $results == /* ]] || results=$root/$results
junit=$results/vcan-junit.xml
vm_log=$results/vm.log
timeout_s=${QUADGW_VCAN_TIMEOUT:-3600}
cpus=${QUADGW_VCAN_CPUS:-2}
memory=${QUADGW_VCAN_MEMORY:-2G}
optional=${QUADGW_VCAN_OPTIONAL:-0}

apt_packages=(qemu-system-x86 linux-image-amd64 busybox-static can-utils iproute2)
pip_package=virtme-ng

t_start=$(date +%s.%N)

log() { printf '[vcan %s] %s\n' "$(date +%H:%M:%S)" "$*"; }
# seconds from $1 to $2 (epoch seconds with fractions), one decimal
span() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

# The VM cannot be booted (or vcan0 not created in it): a skip only when optional.
no_vm() {
    local reason=$1
    log "cannot run the vcan tier in a VM: $reason"
    if [[ $optional == 1 ]]; then
        log "QUADGW_VCAN_OPTIONAL=1: the tier is skipped"
        echo "vcan0: skipped ($reason)"
        exit 0
    fi
    log "failing (set QUADGW_VCAN_OPTIONAL=1 to skip the tier where no VM can be booted)"
    echo "vcan0: error ($reason)"
    exit 3
}

no_verdict() {
    log "no verdict: $1"
    echo "vcan0: error ($1)"
    exit 2
}

as_root() {
    if [[ $(id -u) == 0 ]]; then
        "$@"
    elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
        sudo -n "$@"
    else
        return 1
    fi
}

pkg_installed() {
    [[ $(dpkg-query -W -f='${db:Status-Status}' "$1" 2>/dev/null) == installed ]]
}

# apt-get install the given packages that are not installed yet.
apt_ensure() {
    local missing=() p
    command -v dpkg-query >/dev/null || return 0 # not Debian-like: rely on what is there
    for p in "$@"; do
        pkg_installed "$p" || missing+=("$p")
    done
    ((${#missing[@]})) || return 0
    if [[ ${QUADGW_VCAN_NO_INSTALL:-0} == 1 ]]; then
        log "not installing (QUADGW_VCAN_NO_INSTALL=1): ${missing[*]}"
        return 0
    fi
    log "installing with apt-get: ${missing[*]}"
    if ! as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq ||
        ! as_root env DEBIAN_FRONTEND=noninteractive \
            apt-get install -y -qq -o Dpkg::Use-Pty=0 "${missing[@]}"; then
        log "apt-get install failed (not root, or no package source?)"
        return 0 # the checks that follow say what is missing
    fi
}

# The junit XML's counts: "passed failed skipped total"; errors count as failed.
junit_counts() {
    local python=$py
    [[ -x $python ]] || python=$(command -v python3)
    "$python" - "$1" <<'PY'
import sys
import xml.etree.ElementTree as ET

passed = failed = skipped = 0
for case in ET.parse(sys.argv[1]).getroot().iter("testcase"):
    tags = {child.tag for child in case}
    if tags & {"failure", "error"}:
        failed += 1
    elif "skipped" in tags:
        skipped += 1
    else:
        passed += 1
print(passed, failed, skipped, passed + failed + skipped)
PY
}

# Read the verdict from the junit XML; $1 = pytest's exit status as far as known.
verdict() {
    local pytest_rc=$1 counts passed failed skipped total
    [[ -s $junit ]] || no_verdict "no junit XML at ${junit#"$root"/}"
    counts=$(junit_counts "$junit") || no_verdict "unreadable junit XML at ${junit#"$root"/}"
    read -r passed failed skipped total <<<"$counts"
    log "junit: $total test(s): $passed passed, $failed failed (incl. errors), $skipped skipped"
    local rc=0
    if ((failed > 0)); then
        rc=1
    elif ((passed == 0)); then
        log "zero tests ran (all skipped or deselected): that is not a pass"
        rc=1
    elif [[ $pytest_rc != 0 ]]; then
        log "the XML shows no failure but pytest exited with status $pytest_rc: not a pass"
        rc=1
    fi
    log "total wall time $(span "$t_start" "$(date +%s.%N)") s"
    echo "vcan0: $passed passed, $failed failed"
    exit "$rc"
}

# the tier uses no hypothesis: its plugin is seconds of the guest's start-up
pytest_args=(-m vcan tests/vcan --junitxml="$junit" -p no:cacheprovider -p no:hypothesispytest "$@")

prepare_results() {
    mkdir -p "$results"
    rm -rf "$junit" "$vm_log" "$results"/guest-* "$results/tmp" "$results/timings.txt"
    mkdir -p "$results/tmp" "$results/home" "$results/cache"
}

# --- vcan0 on the host: no VM ------------------------------------------------------------
if [[ ${QUADGW_VCAN_FORCE_VM:-0} != 1 ]] && ip link show vcan0 >/dev/null 2>&1; then
    log "vcan0 exists on this host: running the tier directly, no VM"
    apt_ensure can-utils
    [[ -x $py ]] || no_verdict "no Python at ${py#"$root"/} (set VENV)"
    prepare_results
    set +e
    timeout --kill-after=30 "$timeout_s" "$py" -m pytest "${pytest_args[@]}" </dev/null
    rc=$?
    set -e
    log "pytest exited with status $rc"
    verdict "$rc"
fi

# --- the VM ------------------------------------------------------------------------------
log "no vcan0 on this host: the tier runs in a VM"
apt_ensure "${apt_packages[@]}"

[[ -x $py ]] || no_vm "no Python at ${py#"$root"/} (set VENV to the project venv)"
if [[ ! -x $venv/bin/vng && ${QUADGW_VCAN_NO_INSTALL:-0} != 1 ]]; then
    log "installing $pip_package into ${venv#"$root"/}"
    "$py" -m pip install -q "$pip_package" || log "pip install $pip_package failed"
fi
export PATH="$venv/bin:$PATH" # vng wants virtme-run on PATH
command -v vng >/dev/null || no_vm "vng not found (pip install $pip_package into the venv)"
command -v virtme-run >/dev/null || no_vm "virtme-run not found (pip install $pip_package)"
command -v qemu-system-x86_64 >/dev/null || no_vm "qemu-system-x86_64 not found (apt-get install qemu-system-x86)"
command -v busybox >/dev/null || no_vm "busybox not found (apt-get install busybox-static)"
command -v candump >/dev/null || log "warning: can-utils missing, the candump/cansend tests will skip"

# The newest kernel under /boot that has the vcan module.
kernel=${QUADGW_VCAN_KERNEL:-}
if [[ -z $kernel ]]; then
    while read -r k; do
        [[ -e $k ]] || continue
        ver=${k#/boot/vmlinuz-}
        if compgen -G "/lib/modules/$ver/kernel/drivers/net/can/vcan.ko*" >/dev/null; then
            kernel=$k
            break
        fi
        log "skipping $k: no vcan module under /lib/modules/$ver"
    done < <(printf '%s\n' /boot/vmlinuz-* | sort -rV)
fi
[[ -n $kernel ]] || no_vm "no kernel with the vcan module under /boot (apt-get install linux-image-amd64)"
[[ -f $kernel ]] || no_vm "kernel $kernel does not exist"
[[ -r $kernel ]] || no_vm "kernel $kernel is not readable: run as root"

# The guest imports the project from the venv: make sure it is installed there.
pythonpath=""
if ! (cd / && "$py" -c 'import gateway, nmpc, sim, dbc') >/dev/null 2>&1; then
    if [[ ${QUADGW_VCAN_NO_INSTALL:-0} != 1 ]]; then
        log "the project is not importable from the venv: pip install --no-deps -e ."
        "$py" -m pip install -q --no-deps -e "$root" || log "pip install -e . failed"
    fi
    if ! (cd / && "$py" -c 'import gateway, nmpc, sim, dbc') >/dev/null 2>&1; then
        log "warning: the project is still not importable from the venv; using PYTHONPATH"
        pythonpath=$root
    fi
fi

prepare_results

# The NMPC's and the plant's CasADi functions are compiled to C once and cached
# (XDG_CACHE_HOME). gcc under software emulation takes minutes for them, the host seconds
# to a minute: compile them into the guest's cache folder here (kept between runs;
# nothing to do when it is warm).
warm_cache() {
    [[ ${QUADGW_VCAN_NO_WARM:-0} != 1 ]] || return 0
    local t0 env_args=(XDG_CACHE_HOME="$results/cache")
    t0=$(date +%s.%N)
    [[ -z $pythonpath ]] || env_args+=(PYTHONPATH="$pythonpath")
    if (cd "$root" && env "${env_args[@]}" "$py" -c '
from gateway.assemble import make_controller
from gateway.common.casadi_build import compiled
from gateway.config import load_config
from sim.params import load_params
from sim.vehicle import build_step
make_controller(load_config(), 0.01)
compiled(build_step(load_params()))') >"$results/warm-cache.log" 2>&1; then
        log "CasADi cache for the guest ready in $(span "$t0" "$(date +%s.%N)") s"
    else
        log "warning: could not compile the NMPC on the host (see ${results#"$root"/}/warm-cache.log); the guest will"
    fi
}
warm_cache

# The command run inside the guest, as a script in the results folder.
guest_script=$results/guest.sh
{
    echo '#!/usr/bin/env bash'
    echo 'set -u'
    printf 'results=%q\n' "$results"
    printf 'root=%q\n' "$root"
    printf 'venv=%q\n' "$venv"
    printf 'pythonpath=%q\n' "$pythonpath"
    printf 'pytest_args=(%s)\n' "$(printf '%q ' "${pytest_args[@]}")"
    for var in QUADGW_VCAN_TIME_SCALE QUADGW_VCAN_SCALES QUADGW_VCAN_GATEWAY_CONFIG QUADGW_VCAN_KEEP_ASAMMDF; do
        [[ -z ${!var:-} ]] || printf 'export %s=%q\n' "$var" "${!var}"
    done
    cat <<'GUEST'
now() { date +%s.%N; }
now >"$results/guest-started"
read -r uptime _ </proc/uptime
echo "guest: command started after ${uptime} s of guest uptime, kernel $(uname -r)"
if ! { modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0; }; then
    echo "could not create vcan0 in the guest (modprobe vcan / ip link add failed)" >"$results/guest-error"
    echo "guest: $(cat "$results/guest-error")"
    exit 90
fi
ip -brief link show vcan0
export PATH="$venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
export HOME="$results/home" TMPDIR="$results/tmp" XDG_CACHE_HOME="$results/cache"
export QUADGW_VCAN_RESULTS="$results" CI="${CI:-true}"
[[ -z $pythonpath ]] || export PYTHONPATH="$pythonpath"
cd "$root" || exit 91
echo "guest: starting pytest"
QUADGW_VCAN_T0=$(now)
export QUADGW_VCAN_T0
echo "$QUADGW_VCAN_T0" >"$results/guest-pytest-start"
# pytest, with python-can loaded without its MF4 support (asammdf and pandas, tens of
# seconds here; the tier reads and writes no MF4 trace), as the quadgw processes load it
"$venv/bin/python" -c 'import sys; from gateway.common import mf4; mf4.defer()
import pytest; sys.exit(pytest.main(sys.argv[1:]))' "${pytest_args[@]}"
rc=$?
now >"$results/guest-pytest-end"
echo "$rc" >"$results/guest-pytest-rc"
echo "guest: pytest exited with status $rc"
exit "$rc"
GUEST
} >"$guest_script"

vng_args=(--cpus "$cpus" --memory "$memory" --user root --run "$kernel" --cwd "$root" --rwdir "$root")
[[ ${QUADGW_VCAN_KVM:-0} == 1 ]] || vng_args+=(--disable-kvm)
[[ ${QUADGW_VCAN_VERBOSE:-0} != 1 ]] || vng_args+=(--verbose)
[[ $results == "$root"/* ]] || vng_args+=(--rwdir "$results")
vng_args+=(--exec "bash $(printf '%q' "$guest_script")")

# The closed-loop tests are real time (time-scaled) in the guest; on a machine that other
# jobs load, the VM runs at a higher priority (as root: nice -10) so their load delays the
# guest's deadlines less.
nice_level=${QUADGW_VCAN_NICE:-}
if [[ -z $nice_level ]]; then
    nice_level=0
    [[ $(id -u) != 0 ]] || nice_level=-10
fi
log "booting the VM: kernel $kernel, $cpus vCPU, $memory, $([[ ${QUADGW_VCAN_KVM:-0} == 1 ]] && echo KVM || echo 'software emulation (TCG)'), timeout ${timeout_s} s, nice $nice_level"
log "guest output goes to ${vm_log#"$root"/} and here"
t_boot=$(date +%s.%N)
launcher=()
command -v setsid >/dev/null && launcher=(setsid)
# If this script dies, even by SIGKILL, `timeout` gets SIGTERM and takes the VM down.
if setpriv --help 2>/dev/null | grep -q -- --pdeathsig; then
    launcher+=(setpriv --pdeathsig TERM)
fi
[[ $nice_level == 0 ]] || launcher+=(nice -n "$nice_level")
# Its own session (no terminal), no stdin, `timeout` for the whole VM run.
: >"$vm_log" # exists before `tail -f` opens it
"${launcher[@]}" timeout --kill-after=30 "$timeout_s" vng "${vng_args[@]}" </dev/null >>"$vm_log" 2>&1 &
vm_pid=$!
trap 'log "interrupted: stopping the VM"; kill -TERM -- "-$vm_pid" 2>/dev/null || kill -TERM "$vm_pid" 2>/dev/null; exit 130' INT TERM
tail -n +1 -f --pid="$vm_pid" "$vm_log" &
tail_pid=$!
set +e
wait "$vm_pid"
vm_rc=$?
wait "$tail_pid"
set -e
trap - INT TERM
t_end=$(date +%s.%N)
log "VM exited with status $vm_rc after $(span "$t_boot" "$t_end") s"

if [[ ! -s $results/guest-started ]]; then
    if [[ $vm_rc == 124 || $vm_rc == 137 ]]; then
        no_vm "the VM did not boot within ${timeout_s} s (see ${vm_log#"$root"/})"
    fi
    no_vm "the VM did not boot (vng exit status $vm_rc, see ${vm_log#"$root"/})"
fi
[[ ! -s $results/guest-error ]] || no_vm "$(cat "$results/guest-error")"

# Timings: host clock to the guest's clock at command start (both from the host's RTC).
{
    boot=$(span "$t_boot" "$(cat "$results/guest-started")")
    echo "boot_to_command_s=$boot"
    if [[ -s $results/guest-pytest-end ]]; then
        echo "pytest_in_guest_s=$(span "$(cat "$results/guest-pytest-start")" "$(cat "$results/guest-pytest-end")")"
    fi
    [[ ! -s $results/guest-imports.txt ]] || cat "$results/guest-imports.txt"
    echo "vm_wall_s=$(span "$t_boot" "$t_end")"
    echo "total_wall_s=$(span "$t_start" "$t_end")"
} >"$results/timings.txt"
log "timings: $(tr '\n' ' ' <"$results/timings.txt")"

if [[ $vm_rc == 124 || $vm_rc == 137 ]]; then
    log "the VM run hit the timeout of ${timeout_s} s"
fi
if grep -q '^import_error=' "$results/guest-imports.txt" 2>/dev/null; then
    log "the project was not importable in the guest: $(grep '^import_error=' "$results/guest-imports.txt")"
    [[ -s $results/guest-pytest-rc ]] && echo 1 >"$results/guest-pytest-rc"
fi
pytest_rc=$vm_rc
[[ ! -s $results/guest-pytest-rc ]] || pytest_rc=$(cat "$results/guest-pytest-rc")
verdict "$pytest_rc"
