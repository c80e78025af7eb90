from common.service import main_for
from services.subject.service import SubjectService

raise SystemExit(main_for(SubjectService))
