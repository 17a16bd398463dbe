"""Browser viewer of the walking stack: one more LCM subscriber (live) or a log player (replay).

scene.py builds what the page draws (robot links from atlas_model's primitive shapes, terrain
boxes) and one frame of state from the messages; source.py feeds frames from LCM or a log;
server.py serves the page and the frames over a websocket with per-client flow control (a slow
browser gets fewer frames, counted, and never slows anyone else); snapshot.py screenshots the
page in headless Chromium; animation.py writes a GIF of a run without a browser.
"""
