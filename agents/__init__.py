"""Assistive controllers (scripted and trained), evaluation and plotting for impenv."""
