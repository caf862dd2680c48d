#!/usr/bin/env bash
# A run whose second rollout worker is on "another machine": a Linux network namespace with its own network
# stack (a veth link, 10.77.X.1 here and 10.77.X.2 there, X the first /24 of 10.77.0.0/16 that no interface
# here uses, picked under a lock, so two runs at once get two links) and its own /dev/shm, so DDS can reach it only
# over UDP, as across hosts. Discovery: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET on both sides, with a Fast DDS
# profile per side that restricts DDS to the veth address and loopback (so nothing multicasts on this
# machine's other interfaces). Needs root and iproute2 (`ip netns`); not part of the pytest suite.
#
#   sudo test/run_two_hosts.sh PARAMS_FILE RUN_DIR
#
# Prints how many jobs each worker ran (from SERL_ROS_TRACE), the bytes the remote side's link received and
# sent, and the coordinator's exit code; removes the namespace, the link and every process it started on exit.
# With CUT_AFTER_ROWS=N (and CUT_SECONDS, default 60) the remote machine is cut off: once N generations are
# in metrics.csv the run is asked to pause (after the generation in progress), the link goes down at once,
# mid-generation, comes back CUT_SECONDS later, and 10 s after that the run is resumed.
# With LEASE_SECONDS=S both sides announce a DDS participant lease of S seconds (Fast DDS's default is 20 s):
# with S longer than the cut, neither side drops the other while the link is down, so what the remote worker
# published during the cut (reliable, keep-all) is delivered when the link comes back.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
params="$(realpath "$1")"; run_dir="$(realpath -m "$2")"
netns="serl_two_hosts_$$"
work="$(mktemp -d)"
SERL_ROS_QUIET=1 . "$repo/scripts/setup.sh"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( 1 + $$ % 101 ))}" ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET SERL_ROS_TRACE="$work/trace"
mkdir -p "$work/trace"
remote_pid=""
cleanup() {
  if [[ -n "${KEEP_TRACE:-}" ]]; then cp -r "$work/trace" "$run_dir.trace" 2>/dev/null || true; fi
  if [[ -n "$remote_pid" ]]; then kill -TERM "$remote_pid" 2>/dev/null || true; sleep 1; kill -KILL "$remote_pid" 2>/dev/null || true; fi
  ip netns pids "$netns" 2>/dev/null | xargs -r kill -KILL 2>/dev/null || true
  ip link del "veth_h$$" 2>/dev/null || true
  ip netns del "$netns" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
profile() {  # profile NAME ADDRESS: UDP only, on ADDRESS and loopback
  cat > "$work/$1.xml" <<EOF
<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_$1</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>$2</address><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="serl_$1" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_$1</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>$lease
    </rtps>
  </participant>
</profiles>
EOF
}
lease=""
if [[ -n "${LEASE_SECONDS:-}" ]]; then
  lease="
      <builtin><discovery_config><leaseDuration><sec>$LEASE_SECONDS</sec></leaseDuration></discovery_config></builtin>"
fi
# the link's subnet: one no interface here has yet, chosen and taken under a lock (the addresses are added
# before it is released), so runs side by side (two test sessions) never share an address
exec 9>"${TMPDIR:-/tmp}/serl_two_hosts.lock"
flock -w 60 9
subnet=""
for k in $(seq 0 254); do
  x=$(( ($$ + k) % 255 ))
  if ! ip -o -4 addr show | grep -q " 10\.77\.$x\."; then subnet=$x; break; fi
done
if [[ -z "$subnet" ]]; then echo "run_two_hosts.sh: every 10.77.X.0/24 is in use here; remove old veth links" >&2; exit 1; fi
here_ip=10.77.$subnet.1; there_ip=10.77.$subnet.2
profile here "$here_ip"; profile there "$there_ip"
# the run's key: the coordinator (and its children) and the remote worker know it; its run directory keeps it
export SERL_ROS_RUN_KEY="$(python -c 'import secrets; print(secrets.token_hex(32))')"
ip netns add "$netns"
ip link add "veth_h$$" type veth peer name "veth_r$$"
ip link set "veth_r$$" netns "$netns"
ip addr add "$here_ip/24" dev "veth_h$$"; ip link set "veth_h$$" up
ip netns exec "$netns" ip addr add "$there_ip/24" dev "veth_r$$"
ip netns exec "$netns" ip link set "veth_r$$" up
ip netns exec "$netns" ip link set lo up
flock -u 9; exec 9>&-
echo "the link: $here_ip here, $there_ip in network namespace $netns"
# the remote worker: its own network namespace and its own /dev/shm (no shared-memory transport to here)
FASTRTPS_DEFAULT_PROFILES_FILE="$work/there.xml" OMP_NUM_THREADS=1 ip netns exec "$netns" unshare -m sh -c \
  "mount -t tmpfs none /dev/shm && exec env PATH='$PATH' SERL_ROS_RUN_KEY='$SERL_ROS_RUN_KEY' '$repo/scripts/ros2run' serl_ros rollout_worker --ros-args \
   --params-file '$params' -r __ns:=/serl -r __node:=rollout_worker_remote" > "$run_dir.remote_worker.log" 2>&1 &
remote_pid=$!
trigger() {  # trigger pause|resume: the coordinator's std_srvs/Trigger service, from this side of the link
  FASTRTPS_DEFAULT_PROFILES_FILE="$work/here.xml" python - "$1" <<'PY'
import sys, rclpy
from std_srvs.srv import Trigger
rclpy.init()
node = rclpy.create_node("cut_off_test")
client = node.create_client(Trigger, f"/serl/{sys.argv[1]}")
assert client.wait_for_service(timeout_sec=30.0), "no service"
future = client.call_async(Trigger.Request())
rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
print("cut:", sys.argv[1], future.result().message if future.result() else "no answer", flush=True)
PY
}
if [[ -n "${CUT_AFTER_ROWS:-}" ]]; then
  (
    while [[ ! -f "$run_dir/metrics.csv" || $(( $(wc -l < "$run_dir/metrics.csv") - 1 )) -lt "$CUT_AFTER_ROWS" ]]; do sleep 0.1; done
    ip link set "veth_h$$" down; echo "cut: link down after $CUT_AFTER_ROWS generations at $(date +%s.%N)"
    trigger pause
    sleep "${CUT_SECONDS:-60}"
    ip link set "veth_h$$" up; echo "cut: link up at $(date +%s.%N)"
    sleep 10
    trigger resume
  ) &
fi
set +e
FASTRTPS_DEFAULT_PROFILES_FILE="$work/here.xml" "$repo/scripts/ros2run" serl_ros coordinator --ros-args --params-file "$params" \
  -p "run_dir:=$run_dir" -p workers:=1 -p start_timeout:=60.0
rc=$?
set -e
sleep 1
for f in "$work"/trace/rollout_worker_*.trace; do
  echo "$(basename "$f" .trace): $(grep -c ' ran ' "$f") jobs"
done
rx=$(ip netns exec "$netns" cat "/sys/class/net/veth_r$$/statistics/rx_bytes")
tx=$(ip netns exec "$netns" cat "/sys/class/net/veth_r$$/statistics/tx_bytes")
echo "the remote machine's link: received $rx bytes, sent $tx bytes"
echo "coordinator exit code: $rc"
exit "$rc"
