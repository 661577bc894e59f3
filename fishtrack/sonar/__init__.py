"""Tritech Micron / SeaNet sonar: protocol codec, streaming parser, captures, driver,
emulator, scans and target contacts. Backend-neutral (numpy, pyserial)."""

from .ping import SonarPing as SonarPing

# --- protocol half: codec, parser, capture files, driver, emulator ----------------------
from . import codec as codec
from .codec import Packet as Packet
from .codec import HeadData as HeadData
from .codec import decode_head_data as decode_head_data
from .codec import encode_packet as encode_packet
from .codec import decode_packet as decode_packet
from .codec import head_data_to_ping as head_data_to_ping
from .codec import head_command_from_settings as head_command_from_settings
from .codec import bearing_to_rad as bearing_to_rad
from .codec import rad_to_bearing as rad_to_bearing
from .parser import SeaNetParser as SeaNetParser
from .parser import parse_stream as parse_stream
from .capture import CaptureWriter as CaptureWriter
from .pinglist import PingList as PingList
from .capture import read_capture as read_capture
from .capture import read_capture_records as read_capture_records
from .capture import read_udphub_csv as read_udphub_csv
from .capture import read_udphub_pings as read_udphub_pings
from .capture import open_pings as open_pings
from .v4log import read_v4log as read_v4log
from .v4log import write_v4log as write_v4log
from .driver import MicronDriver as MicronDriver
from .driver import DriverStats as DriverStats
from .driver import SonarError as SonarError
from .driver import HeadSilent as HeadSilent
from .emulator import MicronEmulator as MicronEmulator
from .emulator import BlobScene as BlobScene
from .emulator import Fault as Fault

# --- scans, contacts, synthetic sonar (another engineer's modules): add exports below ----
from .contacts import SonarContact as SonarContact
from .contacts import find_contacts as find_contacts
from .scans import Scan as Scan
from .scans import pings_to_scans as pings_to_scans
from .scans import scans_to_batch as scans_to_batch
from .scans import polar_to_fan as polar_to_fan
from .synth import SonarScene as SonarScene
from .synth import write_dive_sonar as write_dive_sonar
