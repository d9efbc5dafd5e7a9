# CiA 301 network management (drivers/canopen/nmt.py derives its constants from this file): the
# node-control commands, and the states as a heartbeat reports them (the boot-up message, state
# 0x00, reads INITIALISING).
command:
  0x01: start remote node
  0x02: stop remote node
  0x80: enter pre-operational
  0x81: reset node
  0x82: reset communication
state:
  0x00: INITIALISING
  0x04: STOPPED
  0x05: OPERATIONAL
  0x7F: PRE-OPERATIONAL
