<?xml version="1.0" encoding="utf-8"?>
<!-- 70% coloured Lambertian, 30% smooth copper (a delta lobe), chosen by Mitsuba's sample1. -->
<bsdf type="blendbsdf" version="3.0.0">
    <float name="weight" value="0.3"/>
    <bsdf type="diffuse">
        <rgb name="reflectance" value="0.2, 0.5, 0.8"/>
    </bsdf>
    <bsdf type="conductor">
        <string name="material" value="Cu"/>
    </bsdf>
</bsdf>
