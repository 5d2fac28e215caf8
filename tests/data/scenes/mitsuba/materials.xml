<scene version="3.0.0">
    <!-- included by nested.xml: a default, a named BSDF with a colour (an XML material) -->
    <default name="rough" value="0.2"/>
    <bsdf type="diffuse" id="white">
        <rgb name="reflectance" value="0.8, 0.7, 0.6"/>
    </bsdf>
</scene>
