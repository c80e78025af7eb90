from common.service import main_for
from services.rl_agent.service import RlAgent

raise SystemExit(main_for(RlAgent))
