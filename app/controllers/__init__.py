"""The app's controllers, one job each, shared by every browser: the panels (app/panels/) call them and never hold state of their own that another browser needs."""
