"""The avatar server: REST + WebSocket streaming of ``avatar_runtime`` sessions.

``create_app(settings)`` (``server.app``) builds the app; ``server.run.serve(settings)`` (or
``avatar serve``, ``python -m server``) runs it under uvicorn with the production flags. The
wire format is ``server.protocol`` (docs/protocol.md); docs/server.md has the rest. It imports
``avatar_runtime`` only, never torch.
"""
