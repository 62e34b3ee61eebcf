"""The flight computer: MAVLink in -> air data -> gain schedule -> pitch controller -> servo out."""
