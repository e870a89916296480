"""The physics ensemble (``selfex ensemble``): the headline over calibrated physics around a base (``study``) and its table (``report``)."""
