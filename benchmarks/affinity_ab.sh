#!/bin/bash
# CPU affinity A/B for issue 11 (repo root): `teleop-net run --no-dash --duration 10` with the
# roles unpinned, then with the master pinned to CPU 0 and the slave to CPU 1 (all their
# threads, `taskset -a -p` once they exist; link and launcher unpinned), alternating, 3 rounds.
# Prints each run's fidelity figures (misses, lateness p99, late samples, bare-loop p99).
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
for r in 1 2 3; do
 for mode in free pinned; do
  out=$tmp/${mode}_$r.json
  ./tn run --no-dash --duration 10 --json > "$out" 2>/dev/null &
  pid=$!
  if [ $mode = pinned ]; then
    for i in $(seq 1 100); do
      m=$(pgrep -f "teleop_net.cli master" | head -1); s=$(pgrep -f "teleop_net.cli slave" | head -1)
      [ -n "$m" ] && [ -n "$s" ] && break; sleep 0.1
    done
    taskset -a -p -c 0 "$m" >/dev/null; taskset -a -p -c 1 "$s" >/dev/null
  fi
  wait $pid
  python3 - "$out" $mode <<'PY'
import json, sys
d = json.load(open(sys.argv[1])); f = d['fidelity']; R = f.get('roles', {})
m, s = R.get('master', {}), R.get('slave', {})
print(sys.argv[2], 'faithful', f.get('faithful'),
      'miss m/s %.4f %.4f' % (m.get('miss_frac', 0), s.get('miss_frac', 0)),
      'p99 m/s %.2f %.2f ms' % (m.get('lateness_p99_ms', 0), s.get('lateness_p99_ms', 0)),
      'rx_late', m.get('rx_late'), s.get('rx_late'),
      'bare p99 %.2f ms' % (f.get('calibration', {}).get('lateness_p99_us', 0) / 1000))
PY
 done
done
