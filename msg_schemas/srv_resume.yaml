name: srv_resume
kind: service
service: resume
type: std_srvs/srv/Trigger
version: 1
encoding: native
qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
server: coordinator
clients: [any]
description: >-
  Resume a paused run.
fields:
  success:
    type: bool
    description: "response: true if the request was accepted"
  message:
    type: str
    description: "response: why not, or what will happen"
