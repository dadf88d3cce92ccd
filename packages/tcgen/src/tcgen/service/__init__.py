"""`tcgen serve`: the HTTP job service (FastAPI on uvicorn) with durable jobs in SQLite.

from tcgen.service import Settings, create_app, open_backend
app = create_app(Settings(Path("data"), open_backend("local", workers=2)))
"""

from .app import Settings, create_app
from .scheduler import Backend, open_backend
from .server import DataDirBusy, serve
from .states import JobState

__all__ = ["Backend", "DataDirBusy", "JobState", "Settings", "create_app", "open_backend", "serve"]
