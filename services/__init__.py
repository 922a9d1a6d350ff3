"""fingergait.services: the processes (command line, and later the zenoh transport)."""
