#!/usr/bin/env bash
# Runs ParaView's Python on a script under a private virtual X server:
#
#     tests/python/pvrun.sh tests/python/paraview_check.py ARGS...
#
# The same as `xvfb-run -a pvpython SCRIPT ARGS...`, without xvfb-run's races: xvfb-run -a picks
# a display number by looking at lock files and does not wait for its server to exit, so two
# runs at once (cargo runs tests in parallel), or one right after another, can end up talking to
# a server that is not theirs ("bad X server connection", pvpython killed by SIGABRT, seen about
# once in 25 back-to-back runs). Here Xvfb picks a free display itself (-displayfd), the script
# runs against it, and Xvfb is stopped and waited for. Should pvpython still die of a lost X
# connection, the run is retried (3 attempts). Exit status: the script's.
set -u
if [ $# -lt 1 ]; then
    echo "usage: $0 SCRIPT.py [ARGS...]" >&2
    exit 2
fi
command -v Xvfb >/dev/null || { echo "$0: Xvfb not installed (apt-get install xvfb)" >&2; exit 2; }
command -v pvpython >/dev/null || { echo "$0: pvpython not installed (apt-get install python3-paraview)" >&2; exit 2; }

tmp=$(mktemp -d)
xvfb_pid=""
stop_xvfb() {
    if [ -n "$xvfb_pid" ]; then
        kill "$xvfb_pid" 2>/dev/null
        wait "$xvfb_pid" 2>/dev/null
        xvfb_pid=""
    fi
}
trap 'stop_xvfb; rm -rf "$tmp"' EXIT
trap 'exit 130' INT TERM

rc=1
for attempt in 1 2 3; do
    : >"$tmp/display"
    Xvfb -displayfd 3 -screen 0 1280x1024x24 -nolisten tcp -noreset 3>"$tmp/display" 2>"$tmp/xvfb.log" &
    xvfb_pid=$!
    for _ in $(seq 1 200); do  # up to 20 s for the server to report its display
        [ -s "$tmp/display" ] && break
        kill -0 "$xvfb_pid" 2>/dev/null || break
        sleep 0.1
    done
    display=$(tr -dc '0-9' <"$tmp/display")
    if [ -z "$display" ]; then
        echo "$0: Xvfb did not start:" >&2
        cat "$tmp/xvfb.log" >&2
        stop_xvfb
        rc=2
        continue
    fi
    DISPLAY=":$display" pvpython "$@" 2>"$tmp/stderr"
    rc=$?
    stop_xvfb
    if [ "$rc" -ge 128 ] && [ "$attempt" -lt 3 ] && grep -q "bad X server connection" "$tmp/stderr"; then
        echo "$0: pvpython lost its X server (attempt $attempt), retrying" >&2
        continue
    fi
    cat "$tmp/stderr" >&2
    break
done
exit "$rc"
