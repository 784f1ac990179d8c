"""Topic names, QoS profiles and numpy<->message codecs for HA (the one place for the
interface)."""
