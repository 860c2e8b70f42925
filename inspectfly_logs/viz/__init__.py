"""Seeing a flight: a Rerun recording (`recording`) and the report's figures (`figures`).

Both take an analysis and its report and draw them; neither computes anything the
report does not already say. rerun and matplotlib are imported only here.
"""
