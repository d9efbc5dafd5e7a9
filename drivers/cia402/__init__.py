"""CANopen CiA 402 wheel drives: one codec, used by the bridge (:class:`Cia402Host`) and by the
simulated plant (:class:`Cia402Device`).

Wire format (CiA 301 pre-defined connection set, 11-bit ids, little-endian): NMT ``0x000``
(command, node), SYNC ``0x080``, EMCY ``0x080 + node`` (u16 code, u8 error register, 5 bytes),
TPDO1-4 ``0x180/0x280/0x380/0x480 + node``, RPDO1-4 ``0x200/0x300/0x400/0x500 + node``, SDO
requests ``0x600 + node`` and responses ``0x580 + node``, heartbeat ``0x700 + node`` (one state
byte; boot-up 0x00). The drive profile is CiA 402 in cyclic synchronous torque (mode 10) or
velocity (mode 9). Checked against CiA 301/402 as drive manuals (ABB, Beckhoff, Nanotec, Elmo,
Kollmorgen) quote them, the ``canopen`` package (State402, SdoClient, PdoMap) and CANopenNode
(CO_PDO.c: mapping and COB-ID write rules; CO_SYNC.c: SYNC timeout EMCY 0x8100).

Layers: the communication profile is :mod:`drivers.canopen` (CiA 301: the id table, NMT and
heartbeat, SYNC, EMCY, the SDO and PDO codecs, both SDO ends); the device profile builds on it
here:

* ``profile``: controlword values (``CW_*``), the device control they give
  (:data:`DEVICE_CONTROL`) and the way to OPERATION ENABLED (:data:`ENABLE_PATH`), statusword
  states (:func:`statusword_state`), modes, the 0x6000 objects (their names in
  ``profile.yaml``), :class:`Cia402Scaling` (drive units <-> motor turns, turns/s, N m) and the
  PDO layouts the bridge maps (:class:`~drivers.canopen.pdo.PdoLayout`);
* ``host``: :class:`Cia402Host` (a :class:`~drivers.base.DriverHost` with the optional
  bring-up methods ``poll`` / ``arming_done`` / ``arm_error``; its SDOs go through
  :class:`~drivers.canopen.sdo_client.SdoClient`);
* ``device``: :class:`Cia402Device` (a :class:`~drivers.base.DriverDevice`: SDO server, NMT
  slave, PDOs, the 402 state machine) over the object dictionary (``od``) of
  ``drivers/cia402/hil_cia402.eds``, which sits beside it;
* ``kind``: the registry's ``cia402`` kind (:mod:`drivers.registry`).

Every public name of these modules and of :mod:`drivers.canopen` (each module's ``__all__``)
is importable from ``drivers.cia402`` too, as before the split.

SYNC: the bus has exactly one SYNC producer. Neither the host nor the device sends SYNC: the
bridge calls :func:`sync_frame` once per control cycle for the whole bus (all CiA 402 nodes),
after the cycle's RPDOs, from the first :meth:`Cia402Host.arm_frames` on (the 402 bring-up
reads the statusword from TPDO1, which the drive sends on SYNC).

The host does not use ``canopen`` at run time: its bring-up is a handful of expedited SDOs and
its per-cycle path (RPDO out, TPDO in) is precompiled :class:`struct.Struct` code, so nothing
blocks and nothing allocates beyond the frames. The device builds its object dictionary from
the EDS with ``canopen.objectdictionary.import_od`` and implements SDO server, NMT slave, PDOs
and the 402 state machine itself (``canopen``'s LocalNode has no PDO side).
"""

from __future__ import annotations

from .. import canopen
from ..canopen.emcy import *
from ..canopen.ids import *
from ..canopen.nmt import *
from ..canopen.objects import *
from ..canopen.pdo import *
from ..canopen.sdo import *
from ..canopen.sdo_client import *
from ..canopen.sync import *
from ..wire import CodecError
from . import device, host, od, profile
from .device import *
from .host import *
from .od import *
from .profile import *

__all__ = ["CodecError"]
__all__ += canopen.emcy.__all__
__all__ += canopen.ids.__all__
__all__ += canopen.nmt.__all__
__all__ += canopen.objects.__all__
__all__ += canopen.pdo.__all__
__all__ += canopen.sdo.__all__
__all__ += canopen.sdo_client.__all__
__all__ += canopen.sync.__all__
__all__ += device.__all__
__all__ += host.__all__
__all__ += od.__all__
__all__ += profile.__all__
