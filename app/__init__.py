"""The polishcell application: command line today; service, worker and API later."""
