"""Test doubles of the cell: scripted fake drivers so FSM and runner tests run without physics."""
