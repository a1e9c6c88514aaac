"""Policies: what turns the observed pour into an angular velocity command."""
