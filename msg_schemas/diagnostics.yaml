name: diagnostics
kind: topic
topic: /diagnostics
type: diagnostic_msgs/msg/DiagnosticArray
version: 1
encoding: native
qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
publishers: [coordinator, evolution, rollout_worker, experience_filter, learner]
subscribers: [coordinator, any]
description: >-
  The ROS diagnostics convention (absolute name, not under the namespace). Every node publishes its own
  health at 1 Hz (the heartbeat the coordinator supervises); the coordinator also publishes its view of
  every node. The fields below describe each DiagnosticStatus entry; the codec does not encode this type
  (it is used as is).
fields:
  name:
    type: str
    min_length: 1
    description: "'<namespace>/<node name>' for a node's own heartbeat, '<namespace>/coordinator/supervision/<node name>' for the coordinator's view of it"
  level:
    type: int
    enum: [0, 1, 2, 3]
    description: DiagnosticStatus level (OK=0, WARN=1, ERROR=2, STALE=3)
  message:
    type: str
    description: a human-readable summary
  hardware_id:
    type: str
    description: "'<host>:<pid>' of the node for a heartbeat; the run's namespace for a supervision entry"
  values:
    type: list[dict]
    description: "key/value pairs (strings): generation, state, and the drop counters (DropCounter.as_dict)"
