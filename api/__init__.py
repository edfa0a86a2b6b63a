"""daqctl's REST API: FastAPI routers, dependencies, error translation, events and metrics.

The web layer only: every decision about jobs, the e-stop and the hardware is
made in :mod:`daqctl.service`, reached through :mod:`api.dependencies`.
"""
