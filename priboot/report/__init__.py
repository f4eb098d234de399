"""What results look like: score tables and route maps, town maps, tables and PNG writing."""
