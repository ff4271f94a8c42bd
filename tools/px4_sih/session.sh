#!/usr/bin/env bash
# session.sh NAME INSTANCE air|ground -- FLY-ARGS: a fresh PX4 (SIH) in a fresh folder, PX4SET="P=V ..." set first,
# for "air" PX4 takes off itself (MAV_CMD_NAV_TAKEOFF, 2.5 m) before `offboard fly`; PX4 is stopped by its PID.
set -u
HERE=$(cd "$(dirname "$0")" && pwd)
NAME=$1; N=$2; START=$3; shift 3; [ "$1" = "--" ] && shift
PORT=$((14540+N))
WD=$(mktemp -d /tmp/px4sih.$NAME.XXXX)
PID=$(${PX4_COPY:-/tmp/px4_sih_copy}/run.sh "$WD" $N)
echo "px4 pid $PID wd $WD"
for i in $(seq 1 40); do grep -q "Ready for takeoff" $WD/px4.log && break; sleep 1; done
sleep 3
if [ "$START" = air ]; then /work/main/.venv/bin/python $HERE/takeoff.py $PORT 2.5 ${PX4SET:-}; elif [ -n "${PX4SET:-}" ]; then /work/main/.venv/bin/python $HERE/takeoff.py $PORT 0 $PX4SET; fi
OUT=${OUT_ROOT:-/tmp/px4sih_out}/$NAME; mkdir -p $(dirname $OUT); rm -rf $OUT
cd "$(git -C "$HERE" rev-parse --show-toplevel)"
timeout 200 env PYTHONPATH=$PWD /work/main/.venv/bin/python -m offboard.cli fly --url udpin://127.0.0.1:$PORT --out $OUT --set link.sysid=251 "$@" > $OUT.log 2>&1
echo "fly rc $?"
sleep 2
kill $PID; sleep 1; kill -0 $PID 2>/dev/null && { sleep 3; kill -9 $PID 2>/dev/null; }
cp $WD/px4.log $OUT/ 2>/dev/null; ls $WD/log/*/*.ulg > $OUT.ulogs 2>/dev/null
grep -E "phase|mode|RMSE|error max|accepted|result|warning|failsafe|jitter|latency|loop rate" $OUT.log | grep -v "^  telemetry"
