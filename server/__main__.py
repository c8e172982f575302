"""``python -m server``: serve with settings from the environment (``AVATAR_*``)."""

from server.run import serve
from server.settings import Settings

serve(Settings())
