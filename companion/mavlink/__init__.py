"""The companion's MAVLink edge: wire <-> domain translation (codec, geodesy) and links."""
