"""Messages: plain values read out of message objects, and standard messages built."""
