"""Pictures: functions return matplotlib figures; nothing here shows or saves on its own."""
