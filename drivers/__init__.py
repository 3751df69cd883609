"""Drivers: the wire protocol, mock and HIRO drivers, the safety layer, record and replay.

Imports none of the other packages (the import rule): the joint limits here are the driver's own
copy on purpose, the last line of defence that does not trust the planner.
"""

import logging

# Library code logs, applications decide where it goes (the CLIs configure logging).
logging.getLogger(__name__).addHandler(logging.NullHandler())
