from common.service import main_for
from services.scenario_bridge.service import ScenarioBridge

raise SystemExit(main_for(ScenarioBridge))
