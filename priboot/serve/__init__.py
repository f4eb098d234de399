"""The expert as a network service: protocol, server and client."""
