#!/bin/sh
# Inside the vcan VM (PID 1; the host root read-only under a RAM overlay; results go to the
# host through /vcan-out): create vcan0 and run the vcan-marked tests of the checkout.
# Args: ROOT PYTHON NUMBA_CACHE [PYTEST_ARGS...]
root=$1; python=$2; cache=$3; shift 3
export HOME=/root PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$cache
ip link add dev vcan0 type vcan && ip link set up vcan0
cd "$root" || exit 1
# Only the files with vcan tests: collecting the whole suite costs a minute under emulation.
files=$(grep -rl "mark.vcan" tests --include="test_*.py")
"$python" -m pytest -q -p no:cacheprovider --color=no -m vcan "$@" $files
echo $? > /vcan-out/rc
sync
/bin/busybox poweroff -f
