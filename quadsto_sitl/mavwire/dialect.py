"""The MAVLink 2 `common` dialect every process speaks, and its message ids in one table.

Import ``mavlink`` from here rather than from pymavlink directly: this sets ``MAVLINK20``
before pymavlink is first imported, so every parser packs MAVLink 2.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink", "MsgId"]


class MsgId:
    """Message ids by name (the ones this project sends, streams or reads)."""

    HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
    SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
    PING = mavlink.MAVLINK_MSG_ID_PING
    PARAM_REQUEST_READ = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ
    PARAM_REQUEST_LIST = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
    PARAM_VALUE = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
    PARAM_SET = mavlink.MAVLINK_MSG_ID_PARAM_SET
    ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
    ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    REQUEST_DATA_STREAM = mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM
    COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
    COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT
    COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
    SET_ACTUATOR_CONTROL_TARGET = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
    ACTUATOR_CONTROL_TARGET = mavlink.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET
    RADIO_STATUS = mavlink.MAVLINK_MSG_ID_RADIO_STATUS
    FILE_TRANSFER_PROTOCOL = mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL
    AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
    EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT
    DEBUG_FLOAT_ARRAY = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
