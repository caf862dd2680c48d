name: srv_checkpoint
kind: service
service: checkpoint
type: std_srvs/srv/Trigger
version: 1
encoding: native
qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
server: coordinator
clients: [any]
description: >-
  Write a checkpoint of every node at the next generation boundary (a checkpoint command on control, acknowledged on checkpoint_acks); the response tells whether it was requested.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'srv_checkpoint: each Trigger response'
  type: object
  additionalProperties: false
  required: [success, message]
  properties:
    success:
      type: boolean
      description: 'response: true if the request was accepted'
    message:
      type: string
      description: 'response: why not, or what will happen'
