# What error messages call the CiA 301 communication objects (drivers/canopen/objects.py; the
# PDO parameter records are named by objects.pdo_parameter).
object_name:
  0x1000: device type
  0x1001: error register
  0x1005: COB-ID SYNC
  0x1006: communication cycle period
  0x1017: producer heartbeat time
