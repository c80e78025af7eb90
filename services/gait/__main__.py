from common.service import main_for
from services.gait.service import Gait

raise SystemExit(main_for(Gait))
