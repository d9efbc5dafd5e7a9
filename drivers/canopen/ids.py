"""CiA 301 pre-defined connection set: the one table of CANopen CAN ids (COB-IDs)."""

from __future__ import annotations

NODE_ID_MIN = 1
NODE_ID_MAX = 127

# Function codes of the pre-defined connection set (COB-ID = code + node id).
COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY = 0x080
COB_TPDO = (0x180, 0x280, 0x380, 0x480)
COB_RPDO = (0x200, 0x300, 0x400, 0x500)
COB_SDO_RESPONSE = 0x580  # server -> client
COB_SDO_REQUEST = 0x600  # client -> server
COB_HEARTBEAT = 0x700

# The pre-defined connection set as one table: bus-wide objects, and function codes + node id.
# TIME (CiA 301) and LSS (CiA 305: slave -> master 0x7E4, master -> slave 0x7E5) are bus-wide
# too: a drive may produce or consume them whatever its node id.
CANOPEN_BUS_IDS: dict[int, str] = {0x000: "NMT", 0x080: "SYNC", 0x100: "TIME",
                                   0x7E4: "LSS response", 0x7E5: "LSS request"}
CANOPEN_NODE_CODES: dict[int, str] = {
    0x080: "EMCY", 0x180: "TPDO1", 0x200: "RPDO1", 0x280: "TPDO2", 0x300: "RPDO2",
    0x380: "TPDO3", 0x400: "RPDO3", 0x480: "TPDO4", 0x500: "RPDO4", 0x580: "SDO response",
    0x600: "SDO request", 0x700: "heartbeat",
}


def canopen_ids(node_id: int, bus_wide: bool = True) -> dict[int, str]:
    """Every 11-bit id of one node's pre-defined connection set (and, with ``bus_wide``, the
    master's objects every CANopen bus carries), each with what it carries."""
    out = {code + node_id: f"CANopen {what} of node {node_id}"
           for code, what in CANOPEN_NODE_CODES.items()}
    if bus_wide:
        out.update({i: f"CANopen {what}" for i, what in CANOPEN_BUS_IDS.items()})
    return out


def check_node_id(node_id: int) -> None:
    if not (isinstance(node_id, int) and NODE_ID_MIN <= node_id <= NODE_ID_MAX):
        raise ValueError(f"CANopen node id must be {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id!r}")


__all__ = ["CANOPEN_BUS_IDS", "CANOPEN_NODE_CODES", "COB_EMCY", "COB_HEARTBEAT", "COB_NMT",
           "COB_RPDO", "COB_SDO_REQUEST", "COB_SDO_RESPONSE", "COB_SYNC", "COB_TPDO", "NODE_ID_MAX",
           "NODE_ID_MIN", "canopen_ids", "check_node_id"]
