"""The SUMO adapter: the only package that imports libsumo / TraCI.

Nothing is started at import; ``SumoSession`` is a context manager.
"""
