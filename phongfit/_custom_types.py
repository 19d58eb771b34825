"""Names for the array shapes used across phongfit (after `diffrax/_custom_types.py`)."""

from jaxtyping import Array, Bool, Float, Int

RGB = Float[Array, "3"]
Scalar = Float[Array, ""]
LightsRGB = Float[Array, "lights 3"]
Vector3 = Float[Array, "3"]

Points = Float[Array, "pixels 3"]
PixelLights = Float[Array, "pixels lights"]
PixelMask = Bool[Array, "pixels"]
PixelIndex = Int[Array, "pixels"]

ImageHW = Float[Array, "height width 3"]
Observed = Float[Array, "images pixels 3"]
LightsOn = Float[Array, "images lights"]
Weight = Float[Array, "images pixels channels"]  # channels may be 1: the same for all three
ChannelMajor = Float[Array, "channels images pixels"]
ParamVector = Float[Array, "params"]
