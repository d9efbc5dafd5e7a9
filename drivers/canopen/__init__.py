"""CANopen CiA 301, the communication profile CiA 402 drives build on, one layer a module:
the id table (``ids``), NMT and heartbeat (``nmt``), SYNC (``sync``), EMCY (``emcy``), SDO
(``sdo``: the codec and :class:`~drivers.canopen.sdo.SdoServer`, expedited and segmented
transfers over an owner's object access; ``sdo_client``: the other end,
:class:`~drivers.canopen.sdo_client.SdoClient`, expedited transfers with timeouts and
retries), PDO (``pdo``) and the communication objects (``objects``). The protocol's code tables
(EMCY codes, SDO abort codes, NMT commands and states, object names) are YAML files beside
their modules. Nothing here knows a device profile."""
