from common.service import main_for
from services.acquisition.service import Acquisition

raise SystemExit(main_for(Acquisition))
