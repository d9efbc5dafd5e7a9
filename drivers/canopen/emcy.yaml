# CiA 301 EMCY error codes: the classes and the codes drives commonly send. drivers/canopen/emcy.py
# reads them; a text here is what a fault line prints after the code.
emcy_code:
  0x0000: error reset or no error
  0x1000: generic error
  0x2000: current
  0x2100: current, device input side
  0x2200: current inside the device
  0x2300: current, device output side
  0x3000: voltage
  0x3100: mains voltage
  0x3200: voltage inside the device
  0x3210: DC link over-voltage
  0x3220: DC link under-voltage
  0x3300: output voltage
  0x4000: temperature
  0x4100: ambient temperature
  0x4200: device temperature
  0x4210: excess temperature device
  0x4310: excess temperature drive
  0x5000: device hardware
  0x6000: device software
  0x6100: internal software
  0x6200: user software
  0x6300: data set
  0x7000: additional modules
  0x7300: sensor
  0x8000: monitoring
  0x8100: communication (SYNC timeout)
  0x8110: CAN overrun (objects lost)
  0x8120: CAN in error passive mode
  0x8130: life guard error or heartbeat error
  0x8140: recovered from bus off
  0x8150: CAN-ID collision
  0x8200: protocol error
  0x8210: PDO not processed due to length error
  0x8220: PDO length exceeded
  0x8240: unexpected SYNC data length
  0x8250: RPDO timeout
  0x8400: velocity speed controller (overspeed)
  0x8611: following error
  0x9000: external error
  0xF000: additional functions
  0xFF00: device specific
