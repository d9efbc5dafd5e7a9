# What error messages call the CiA 402 objects (drivers/cia402/profile.py).
object_name:
  0x603F: error code
  0x6040: controlword
  0x6041: statusword
  0x605A: quick stop option code
  0x6060: modes of operation
  0x6061: modes of operation display
  0x6064: position actual value
  0x606C: velocity actual value
  0x6071: target torque
  0x6072: max torque
  0x6076: motor rated torque
  0x6077: torque actual value
  0x60C2: interpolation time period
  0x60FF: target velocity
  0x6502: supported drive modes
