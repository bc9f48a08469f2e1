"""The leader's live view (`--web HOST:PORT`): a read-only page that follows the mission.

`server.LiveView` serves it from a background thread with aiohttp (the optional `[web]`
extra); `server.check_web_address` decides where it may listen. docs/recording.md describes
the page.
"""
