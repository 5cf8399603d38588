"""``python -m jaxface.deform.native``: build the kernel now (if it can be) and say which apply path
jaxface uses, and why."""

from . import status

print(status())
