"""The Python client of the avatar server (``avatar_client``); it imports none of our packages."""
