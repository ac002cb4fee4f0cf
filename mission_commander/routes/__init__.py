"""One APIRouter per resource, mounted under /api/v1 by mission_commander.main."""
