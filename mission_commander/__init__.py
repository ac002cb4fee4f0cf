"""mrcf mission commander (FastAPI): mission upload, reliable distribution, status.

Planned in the deployment issue; the package exists so the repository layout is complete.
"""
