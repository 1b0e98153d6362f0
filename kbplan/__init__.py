"""kbplan: trajectory planning for hydraulic knuckle boom cranes."""

__version__ = "0.1.0"
