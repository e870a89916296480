"""A controller module that does not parse."""

def make_agents(:
