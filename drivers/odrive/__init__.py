"""ODrive "CAN Simple": one codec, used by the bridge (:class:`OdriveHost`) and by the simulated
plant (:class:`OdriveDevice`).

Wire format: 11-bit id ``node_id << 5 | cmd_id``, little-endian, IEEE-754 f32. Checked against
ODrive's own sources: firmware 0.5.x ``Firmware/communication/can/can_simple.cpp`` (ODrive v3.6),
the 0.6.x messages generated from ODrive's DBC (``can_simple_messages.hpp`` and ``ODriveEnums.h`` in
odriverobotics/ODriveArduino) and the official ROS node (odriverobotics/ros_odrive), whose frame
lengths the host copies (Set_Input_Torque and Set_Axis_State 4 bytes, Clear_Errors 1 byte).

Modules:

* ``protocol``: ids, layouts, enums and error tables (their names and codes in ``enums.yaml``)
  and the codec: ``encode_*`` / ``decode_*`` pure functions over ``bytes`` (decoders raise
  :class:`CodecError` on a wrong length and return floats as found, NaN included), plus
  :func:`make_frame` / :func:`make_request` that wrap a payload in a :class:`can.Message`;
* ``host``: :class:`OdriveHost` (a :class:`~drivers.base.DriverHost`);
* ``device``: :class:`OdriveDevice` (a :class:`~drivers.base.DriverDevice`);
* ``kind``: the registry's ``odrive`` kind (:mod:`drivers.registry`).

Every public name of the modules (their ``__all__``) is importable from ``drivers.odrive`` too.

Firmware differences that matter here:

====================  ===============================  ===================================
                      0.6.x (Pro, S1; default)         0.5.x (v3.6)
====================  ===============================  ===================================
heartbeat bytes 5-7   procedure_result, traj_done b0   motor / encoder / controller flags,
                                                       traj_done = bit 7 of byte 7
axis error bits       ODriveError (0x01000000 =        Axis.Error (0x800 = WATCHDOG_TIMER_
                      WATCHDOG_TIMER_EXPIRED)          EXPIRED, 0x4000 = ESTOP_REQUESTED)
0x03                  Get_Error (active, disarm)       Get_Motor_Error (u64)
0x18 Clear_Errors     u8 identify                      no payload
0x1C                  Get_Torques (cyclic)             Get_ADC_Voltage: no torque feedback
Get_* requests        RTR                              RTR or DLC 0
====================  ===============================  ===================================
"""

from __future__ import annotations

from . import device, host, protocol
from .device import *
from .host import *
from .protocol import *

__all__ = [*protocol.__all__, *host.__all__, *device.__all__]
