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
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'srv_resume: each Trigger response'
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
