"""The daemon's HTTP API and live dashboard (FastAPI, served by uvicorn in the daemon's process)."""
