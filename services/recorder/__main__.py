"""``python -m services.recorder``: record everything under the prefix to MCAP."""

from common.service import main_for
from services.recorder.service import Recorder

raise SystemExit(main_for(Recorder))
