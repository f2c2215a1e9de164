"""LoCUS's MAVLink, sans I/O: what the ground station and the vehicle emulator both speak.

This package owns no socket, opens no file, reads no environment and changes none at
import; it depends on pymavlink (the codec) and numpy (the bulk payload decoders) only.
The ground station (``gcs``) and the emulator (``mavlink_sim``) both import it; it imports
neither (an import-linter contract in pyproject.toml says so, and CI checks it).

Modules (import the one you need; this ``__init__`` imports nothing, so a module that needs
only plain numbers, e.g. :mod:`locus_mavlink.enums`, does not load pymavlink):

* :mod:`~locus_mavlink.codec` the pymavlink MAVLink 2 codec (ArduPilot dialect), identities
  (``GCS_SYSID``), packing, signing (keys from bytes, timestamps, rejection counters).
* :mod:`~locus_mavlink.parser` :class:`~locus_mavlink.parser.FrameParser`, the one frame
  parser of every link: ``feed(bytes) -> (messages, counts)``.
* :mod:`~locus_mavlink.ardupilot` the ArduCopter profile: modes, arming rules, parameters.
* :mod:`~locus_mavlink.co2` the CO2 reading's carrier (``NAMED_VALUE_FLOAT "CO2"``).
* :mod:`~locus_mavlink.units` MAVLink's integer units to SI and back.
* :mod:`~locus_mavlink.enums` MAVLink numbers as plain ints (no pymavlink import).
* :mod:`~locus_mavlink.urls` link URLs (``udpin:HOST:PORT`` ...), checked for form only.
* :mod:`~locus_mavlink.tlog` the ``.tlog`` format and the fast record splitter.
* :mod:`~locus_mavlink.payloads` payloads decoded in bulk (numpy) or one by one without
  pymavlink's second CRC pass.
"""

__all__ = ["ardupilot", "co2", "codec", "enums", "parser", "payloads", "tlog", "units", "urls"]
