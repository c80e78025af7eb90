from common.service import main_for
from services.state_estimator.service import StateEstimator

raise SystemExit(main_for(StateEstimator))
