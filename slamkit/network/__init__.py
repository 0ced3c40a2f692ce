"""Robot-to-server mapping over Zenoh: ``slamkit stream`` on the robot, ``slamkit serve`` on the server."""
