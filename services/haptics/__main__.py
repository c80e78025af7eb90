from common.service import main_for
from services.haptics.service import Haptics

raise SystemExit(main_for(Haptics))
