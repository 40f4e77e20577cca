#!/usr/bin/env bash
# The field path on real pool logs of a 6-thruster BlueROV2-style vehicle, with nothing but
# auvtune: yaw and heave identified on five logs, checked on three held out, then heading
# and depth controllers tuned on the identified vehicle.
#
#   bash examples/pool-logs.sh [LOG_FOLDER] [OUT_FOLDER]
#
# LOG_FOLDER holds the telemetry_log_*.csv files (t_epoch, depth_m, yaw_deg in degrees that
# wrap, the normalised commands surge_cmd .. yaw_cmd, throttle_pct, mode).
set -euo pipefail
D=${1:-../shared/data/logs/bluerov-pool}
OUT=${2:-pool-logs}
VEHICLE=$(dirname "$0")/pool-bluerov2.toml
if [ ! -f "$D/telemetry_log_20260731_094244.csv" ]; then
  echo "error: LOG_FOLDER = '$D': expected the folder of the pool logs (docs/sysid.md, From your own logs, says where they are published)" >&2
  exit 2
fi
mkdir -p "$OUT"
MAPS=(
  --map t_epoch=time
  --map yaw_deg=psi*0.017453292519943295   # degrees to radians (wrap-around is unwrapped)
  --map depth_m=z_n
  --map surge_cmd=cmd_surge --map strafe_cmd=cmd_strafe
  --map heave_cmd=cmd_heave --map yaw_cmd=cmd_yaw
  --map throttle_pct=gain*0.01             # the mixer's gain: throttle in percent
)
WHERE=(--where 'mode!=idle' --where 'depth_m>0.2')   # submerged and driven
TRAIN=(094244 095000 095620 100058 105630)
TEST=(112541 112950 114323)
train=(); for t in "${TRAIN[@]}"; do train+=("$D/telemetry_log_20260731_$t.csv"); done
test=(); for t in "${TEST[@]}"; do test+=("$D/telemetry_log_20260731_$t.csv"); done

auvtune identify "${train[@]}" --model yaw --free N_r,N_rdot,N_0 --method sim \
  --vehicle "$VEHICLE" "${MAPS[@]}" "${WHERE[@]}" --out "$OUT/pool-yaw.toml" --name pool-yaw
auvtune validate "${test[@]}" --model yaw --vehicle "$OUT/pool-yaw.toml" \
  "${MAPS[@]}" "${WHERE[@]}" --out "$OUT/validate-yaw"

auvtune identify "${train[@]}" --model heave --free Z_w,Z_wdot,Z_0 --method sim \
  --vehicle "$OUT/pool-yaw.toml" "${MAPS[@]}" "${WHERE[@]}" --out "$OUT/pool-rov.toml" \
  --name pool-rov
auvtune validate "${test[@]}" --model heave --vehicle "$OUT/pool-rov.toml" \
  "${MAPS[@]}" "${WHERE[@]}" --out "$OUT/validate-heave"

# controllers for the identified vehicle: sway and pitch are out of N's and Z's reach on it,
# so each sliding-mode design places two eigenvalues
# on the vehicle's T200s: on ideal thrusters the 618 kg heave mass asks for kN
auvtune tune heading --vehicle "$OUT/pool-rov.toml" --thrusters t200 --db "$OUT/pool.db"
auvtune tune diving --vehicle "$OUT/pool-rov.toml" --thrusters t200 --db "$OUT/pool.db"
