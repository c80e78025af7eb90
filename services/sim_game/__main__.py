from common.service import main_for
from services.sim_game.service import SimGameService

raise SystemExit(main_for(SimGameService))
